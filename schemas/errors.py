"""The two error types of the contract: one for bad messages, one for bad rig files."""

from __future__ import annotations


class SchemaError(ValueError):
    """A message that does not meet the wire contract.

    ``message`` is the message type (``ModuleState``...), ``field`` the offending field
    (``""`` for the message as a whole) and ``problem`` what is wrong with it.
    """

    def __init__(self, message: str, field: str, problem: str) -> None:
        self.message = message
        self.field = field
        self.problem = problem
        where = f"{message}.{field}" if field else message
        super().__init__(f"{where}: {problem}")


class RigError(ValueError):
    """A rig description that cannot be used: names the file, the field and the problem."""

    def __init__(self, source: str, field: str, problem: str) -> None:
        self.source = source
        self.field = field
        self.problem = problem
        where = f"{source}: {field}" if field else source
        super().__init__(f"{where}: {problem}")
