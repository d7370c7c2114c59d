"""The map of ``co3mandr workspace`` (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

import numpy as np

from coordinator.workspace import WorkspaceMap
from schemas.rig import Rig


def plot_workspace(rig: Rig, ws: WorkspaceMap, mass: float, path: str) -> None:
    """Write a PNG: feasible with every module, with any one lost, infeasible; the anchors."""
    from co3mandr.plotting import pyplot, save

    plt = pyplot()
    from matplotlib.colors import ListedColormap

    level = np.where(ws.spare, 2, np.where(ws.full, 1, 0)).astype(float)
    level[~ws.in_box] = np.nan
    fig, ax = plt.subplots(figsize=(8, 6))
    step_a = ws.a[1] - ws.a[0] if len(ws.a) > 1 else 1.0
    step_b = ws.b[1] - ws.b[0] if len(ws.b) > 1 else 1.0
    extent = (ws.a[0] - step_a / 2, ws.a[-1] + step_a / 2, ws.b[0] - step_b / 2,
              ws.b[-1] + step_b / 2)
    ax.imshow(level, origin="lower", extent=extent, vmin=0, vmax=2, aspect="equal",
              cmap=ListedColormap(["#e8e8e8", "#9ecae1", "#3182bd"]), interpolation="nearest")
    anchors = rig.anchors()
    ax.plot(anchors[:, ws.axes[0]], anchors[:, ws.axes[1]], "kv", label="cable exit points")
    names = "xyz"
    ax.set(xlabel=f"{names[ws.axes[0]]} (m)", ylabel=f"{names[ws.axes[1]]} (m)",
           title=f"{rig.name}: {mass:g} kg at {names[ws.fixed[0]]} = {ws.fixed[1]:g} m")
    from matplotlib.patches import Patch

    ax.legend(handles=[
        Patch(color="#3182bd", label=f"holds with any one module lost "
                                     f"({ws.spare_fraction * 100:.0f} %)"),
        Patch(color="#9ecae1", label=f"holds with every module ({ws.full_fraction * 100:.0f} %)"),
        Patch(color="#e8e8e8", label="cannot hold")], loc="lower right", fontsize=8)
    save(fig, path)
