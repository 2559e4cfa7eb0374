"""``python -m sim.humans build``: write the shipped human mesh under assets/humans/; ``probe``: look at it."""

from __future__ import annotations

from pathlib import Path

from sg.core.cli import make_parser
from sim.humans.asset import ASSET_PATH, REGIONS

DEFAULT_SOURCE = Path(__file__).resolve().parents[2].parent / "shared" / "assets" / "makehuman"


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    p = make_parser("python -m sim.humans", "Build the shipped MakeHuman mesh for WorldConfig(avatar='mesh') under "
                    "assets/humans/, or probe it with head-camera pictures and MediaPipe (docs/sensing.md).")
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="decimate the MakeHuman body, collapse its weights, write the .npz and README",
                       formatter_class=p.formatter_class)
    b.add_argument("--source", type=Path, default=DEFAULT_SOURCE, help="folder with base.obj, default.mhskel, "
                   "default_weights.mhw")
    b.add_argument("--triangles", type=int, default=5000, help="target body triangles")
    b.add_argument("--out", type=Path, default=ASSET_PATH, help="output .npz")
    pr = sub.add_parser("probe", help="head-camera PNGs of people waving, and MediaPipe Holistic's detection rates",
                        formatter_class=p.formatter_class)
    pr.add_argument("--out", type=Path, required=True, help="folder for the PNGs and probe.json")
    pr.add_argument("--frames", type=int, default=30, help="frames per avatar kind and distance")
    pr.add_argument("--distances", type=float, nargs="+", default=[2.0, 3.5], help="metres")
    args = p.parse_args(argv)
    if args.cmd == "probe":
        if args.frames < 1 or min(args.distances) < 0.5:
            p.exit(2, "python -m sim.humans probe: --frames must be >= 1 and --distances >= 0.5 m\n")
        from sim.humans.probe import run

        run(args.out, args.frames, args.distances)
        return
    if not 500 <= args.triangles <= 26756:
        p.exit(2, "python -m sim.humans build: --triangles must be within 500..26756\n")
    from sim.humans.build import build, write
    from sim.humans.makehuman import MakeHumanError

    try:
        arrays = build(args.source, args.triangles)
    except (MakeHumanError, OSError, ImportError) as e:
        p.exit(2, f"python -m sim.humans build: {e}\n")
    write(arrays, args.source, args.triangles, args.out)
    counts = ", ".join(f"{r} {int((arrays['region'] == k).sum())}" for k, r in enumerate(REGIONS))
    print(f"wrote {args.out} ({args.out.stat().st_size / 1024:.0f} KiB): {len(arrays['vertices'])} vertices, "
          f"{len(arrays['faces'])} triangles ({counts})")


if __name__ == "__main__":
    main()
