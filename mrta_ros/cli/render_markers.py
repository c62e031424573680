"""``mrta-render-markers``: draw /mrta/markers of one instant of a recorded run (PNG).

    mrta-render-markers RUN_DIR_OR_MCAP [--at SIM_S] [--out FILE.png]

Reads the bag the recorder wrote (``mrta-dispatcher --record DIR --markers``), takes the
/mrta/markers message whose header stamp is nearest to ``--at`` (default: the middle of
the recording) and draws it with ``mrta_msgs_py.markers.draw_markers``: the picture in
docs/visualisation.md is made this way.
"""
from __future__ import annotations

import argparse
import glob
import os
import sys


def read_markers(path: str) -> list:
    """[(stamp_s, MarkerArray)] of a .mcap file or a recorder directory, in order."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    files = sorted(glob.glob(os.path.join(path, "*.mcap"))) if os.path.isdir(path) else [path]
    if not files:
        raise FileNotFoundError(f"no .mcap file in {path!r}")
    out = []
    for name in files:
        with open(name, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _, _, _, msg in reader.iter_decoded_messages(topics=["/mrta/markers"]):
                stamp = next((m.header.stamp for m in msg.markers), None)
                if stamp is not None:
                    out.append((stamp.sec + stamp.nanosec * 1e-9, msg))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="mrta-render-markers", description=__doc__.split("\n")[0])
    p.add_argument("bag", help="recorder output directory or .mcap file")
    p.add_argument("--at", type=float, default=None, help="sim time [s] (default: middle of the run)")
    p.add_argument("--out", default="markers.png")
    args = p.parse_args(argv)
    frames = read_markers(args.bag)
    if not frames:
        print(f"mrta-render-markers: no /mrta/markers messages in {args.bag}", file=sys.stderr)
        return 1
    at = args.at if args.at is not None else 0.5 * (frames[0][0] + frames[-1][0])
    stamp, msg = min(frames, key=lambda f: abs(f[0] - at))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mrta_msgs_py.markers import draw_markers

    fig, ax = plt.subplots(figsize=(7, 7))
    draw_markers(msg, ax, title=f"/mrta/markers at t = {stamp:.1f} s ({len(msg.markers)} markers)")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out} (t = {stamp:.1f} s, {len(frames)} marker frames in the bag)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
