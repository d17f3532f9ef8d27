"""The paper's Figs. 4 and 6 from a simulated run: each wire's x_i − x_di over time,
one panel per wire, with grasp, loss, escape and seat events marked."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

MARKS = {"grasped": ("tab:blue", "grasp"), "lost_grip": ("tab:red", "lost"),
         "escaped": ("tab:orange", "escaped"), "seated": ("tab:green", "seated"),
         "home": ("black", "home")}


def plot_errors(res, path: str) -> None:
    tr = res.trace
    t = np.array(tr.t)
    tips = np.array(tr.tips_px)            # (T, N, 2), ground truth at the camera rate
    err = tips - res.grooves_px[None, :, :]
    n = len(res.colors)
    fig, axes = plt.subplots(n, 1, figsize=(8, 1.9 * n + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    s = res.summary
    for i, ax in enumerate(axes):
        color = res.colors[i]
        ax.plot(t, err[:, i, 0], lw=1.2, label="u (column)")
        ax.plot(t, err[:, i, 1], lw=1.2, label="v (row)")
        ax.axhline(0, color="0.6", lw=0.6)
        ax.set_ylabel("px")
        ax.set_title(f"({chr(97 + i)}) position error of the {color} wire, "
                     f"$x_{{{i + 1}}} - x_{{d{i + 1}}}$", fontsize=9, loc="left")
        for e in s["events"]:
            if e["wire"] == color and e["kind"] in MARKS:
                c, lab = MARKS[e["kind"]]
                ax.axvline(e["t"], color=c, lw=0.9, ls="--")
                ax.text(e["t"], ax.get_ylim()[1], f" {lab}", color=c, fontsize=7, va="top")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("t (s)")
    ct = s["cycle_time_s"]
    fig.suptitle(f"cellctl sim {s['scenario']} (seed {s['seed']}, {s['recipe']}): "
                 f"{'all seated' if s['success'] else 'FAILED'}"
                 + (f", cycle {ct:.2f} s" if ct else ""), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
