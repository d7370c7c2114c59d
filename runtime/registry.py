"""A small registry of named implementations with lazy import, as python-can keeps its bus
interfaces: built-in entries name ``"module:attribute"`` and are imported only when chosen;
other packages add their own through an entry-point group (``co3mandr.hardware`` for the
hardware backends, ``co3mandr.qp`` for the QP backends) without editing ours::

    [project.entry-points."co3mandr.hardware"]
    my-winch = "my_lab.winch:MyWinch"
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from importlib import metadata
from typing import Any


class Registry:
    """Named implementations of one ``kind`` (for messages: "hardware backend")."""

    def __init__(self, kind: str, builtins: Mapping[str, str], group: str | None = None,
                 about: Mapping[str, Any] | None = None, attribute: str = "") -> None:
        self.kind = kind
        self.group = group
        self._targets = dict(builtins)
        self._about = dict(about or {})
        self._attribute = attribute
        self._loaded: dict[str, Any] = {}
        self._scanned = False

    def _scan(self) -> None:
        if self._scanned or self.group is None:
            return
        self._scanned = True
        for entry in metadata.entry_points(group=self.group):
            self._targets.setdefault(entry.name, entry.value)

    def about(self, name: str, default: Any = None) -> Any:
        """What the entry ``name`` says of itself (a backend's abilities): given with the
        built-in entries or :meth:`register`, else the implementation's own ``attribute``
        (imported for it), else ``default``; ValueError for an unknown name."""
        if name in self._about:
            return self._about[name]
        implementation = self.get(name)
        return getattr(implementation, self._attribute, default) if self._attribute else default

    def register(self, name: str, target: Any, about: Any = None) -> None:
        """Add an entry at run time: an object, or a ``"module:attribute"`` string, with what
        it says of itself (:meth:`about`)."""
        if about is not None:
            self._about[name] = about
        else:
            self._about.pop(name, None)
        if isinstance(target, str):
            self._targets[name] = target
            self._loaded.pop(name, None)
        else:
            self._targets[name] = f"<object {target!r}>"
            self._loaded[name] = target

    def unregister(self, name: str) -> None:
        """Remove an entry added at run time (KeyError if there is none)."""
        del self._targets[name]
        self._loaded.pop(name, None)
        self._about.pop(name, None)

    def names(self) -> list[str]:
        """Every known name: built in, registered, and from the entry-point group."""
        self._scan()
        return sorted(self._targets)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name in self.names()

    def get(self, name: str) -> Any:
        """The implementation registered as ``name``, imported on first use; ValueError that
        lists the known names, or says why it could not be loaded."""
        if name in self._loaded:
            return self._loaded[name]
        self._scan()
        target = self._targets.get(name)
        if target is None:
            raise ValueError(f"unknown {self.kind} {name!r}; known: {', '.join(self.names())}")
        module_name, _, attribute = target.partition(":")
        try:
            value: Any = importlib.import_module(module_name)
            for part in attribute.split(".") if attribute else ():
                value = getattr(value, part)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"{self.kind} {name!r} ({target}) cannot be loaded: {exc}") from None
        self._loaded[name] = value
        return value
