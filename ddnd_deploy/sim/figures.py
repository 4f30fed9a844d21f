"""Top-down trajectory figure of one scene's flights."""

from __future__ import annotations

from ddnd_deploy.plotting import pyplot, save_png

COLOURS = {"float": "#1f77b4", "int8": "#d62728", "truth": "#2ca02c"}


def trajectory_figure(path, scene, flights, radius: float, title: str) -> None:
    plt = pyplot()
    from matplotlib.patches import Rectangle  # after pyplot(): matplotlib is imported lazily

    lo, hi = scene.bounds.lo, scene.bounds.hi
    w, d = hi[0] - lo[0], hi[2] - lo[2]
    fig, ax = plt.subplots(figsize=(4.5, max(3.0, min(9.0, 4.5 * d / max(w, 1e-3)))), dpi=80)
    ax.add_patch(Rectangle((lo[0], lo[2]), w, d, fill=False, lw=2, color="k"))
    for b in scene.obstacles:
        ax.add_patch(Rectangle((b.lo[0], b.lo[2]), b.hi[0] - b.lo[0], b.hi[2] - b.lo[2], color="#888888"))
    for f in flights:
        c = COLOURS.get(f.executor, None)
        ax.plot(f.path[:, 0], f.path[:, 1], "--" if f.executor == "truth" else "-", color=c, lw=1.5,
                label=f"{f.executor}: {'collided' if f.collided else 'clear'}, {f.distance:.1f} m")
        if f.collided:
            ax.plot(f.path[-1, 0], f.path[-1, 1], "x", color=c, ms=9, mew=2)
    ax.plot(flights[0].path[0, 0], flights[0].path[0, 1], "o", color="k", ms=5)
    ax.set_aspect("equal")
    ax.set_xlim(lo[0] - 0.3, hi[0] + 0.3)
    ax.set_ylim(lo[2] - 0.3, hi[2] + 0.3)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    save_png(fig, path)
