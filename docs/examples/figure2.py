"""The paper's Figure 2 (position errors of the three followers) from Python, with sff's API.

    python docs/examples/figure2.py [--duration-s 60] [--out runs/figure2]

Runs the paper's example as `sff run` does (a plant and three follower processes over Zenoh),
opens the results as an xarray Dataset and draws |e_i1|(t) per follower and its x, y, z
components - the quantities of the paper's Fig. 2 - into OUT/figure2.png.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import sff  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=60.0)
    parser.add_argument("--out", type=Path, default=Path("runs") / "figure2")
    args = parser.parse_args()

    run = sff.run("paper", {"sim.duration_s": args.duration_s}, out=args.out, figures=False)
    if run.exit_code != 0:
        raise SystemExit(f"the run ended {run.status} (exit {run.exit_code}): {run.message}")
    ds = run.dataset
    error = ds.q - ds.q_des  # (time, follower, axis), in m
    norm = np.sqrt((error**2).sum("axis"))

    fig, axes = plt.subplots(2, 2, figsize=(9, 6), sharex=True)
    for fid in ds.follower.values:
        axes[0, 0].semilogy(ds.time, norm.sel(follower=fid), label=f"follower {fid}")
        for ax, axis in zip(axes.flat[1:], ("x", "y", "z")):
            ax.plot(ds.time, error.sel(follower=fid, axis=axis), label=f"follower {fid}")
    axes[0, 0].set_ylabel("|e_i1| [m]")
    axes[0, 0].legend()
    for ax, axis in zip(axes.flat[1:], ("x", "y", "z")):
        ax.set_ylabel(f"e_i1,{axis} [m]")
        ax.set_yscale("symlog", linthresh=1e-3)
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(f"Liu, Cao and Liu (2017), Fig. 2 with sff: {ds.attrs['scenario']}, law {ds.attrs['law']}")
    fig.tight_layout()
    path = run.run_dir / "figure2.png"
    fig.savefig(path, dpi=110)
    for f in run.summary["followers"]:
        settle = f["settle_time_s"]
        print(f"follower {f['id']}: final |e1| = {f['final_position_error_m']:.3e} m, "
              f"settled (|e1| < {run.summary['tolerance_m']} m) at {'-' if settle is None else f'{settle:.2f} s'}")
    print(f"figure: {path}")
    run.close()


if __name__ == "__main__":
    main()
