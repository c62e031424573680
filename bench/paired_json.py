"""Paired statistics of a saved ``mrta compare --json`` output against any of its policies.

``mrta compare`` prints its paired table against the first ``-p`` policy only; this reads the
per-scenario costs it saved and prints the same statistics (core.evaluate.paired_comparison:
mean cost, mean of 100 (c - c_ref) / c_ref, its sd, the paired t, files lower) against each
``--ref`` label in turn, over all files or over those whose path contains ``--subset``:

    mrta compare --scenario runs/heldout/gaussian runs/confirm/gaussian -p bfo \\
        -p mrtagent=mrtagent-ppo-gaussian-10 -p mrtagent=RUN/model.pt --json > cmp.json
    python bench/paired_json.py cmp.json --ref bfo --ref mrtagent=mrtagent-ppo-gaussian-10 \\
        --subset heldout --subset confirm
"""
import argparse
import json
import sys

from mrta_ros.core.evaluate import paired_comparison


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("json", help="the stdout of mrta compare --json")
    ap.add_argument("--ref", action="append", required=True, help="reference policy label (repeatable)")
    ap.add_argument("--subset", action="append", default=[],
                    help="also report the files whose path contains this string (repeatable)")
    args = ap.parse_args(argv)
    with open(args.json, encoding="utf-8") as f:
        doc = json.load(f)
    costs, files = doc["costs"], doc["files"]
    for ref in args.ref:
        if ref not in costs:
            sys.exit(f"--ref {ref!r} is not among the policies of {args.json}: {list(costs)}")
    for name in [None] + args.subset:
        keep = [i for i, p in enumerate(files) if name is None or name in p]
        if not keep:
            sys.exit(f"--subset {name!r}: no file path of {args.json} contains it")
        sub = {k: [v[i] for i in keep] for k, v in costs.items()}
        for ref in args.ref:
            print(f"## {name or 'all'} ({len(keep)} files), paired against {ref}")
            print("| policy | mean cost | vs ref | sd | t | lower | ratio of means |")
            print("|---|---:|---:|---:|---:|---:|---:|")
            ref_mean = sum(sub[ref]) / len(keep)
            for r in paired_comparison(sub, ref):
                if r["policy"] == ref:
                    continue
                print(f"| {r['policy']} | {r['mean']:.1f} | {r['diff_pct']:+.3f} % | {r['sd_pct']:.3f} % | "
                      f"{r['t']:+.2f} | {r['lower']}/{r['n']} | {r['mean'] / ref_mean:.4f} |")
            print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
