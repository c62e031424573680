"""The wire codec with orjson against the stdlib json alone, on the records of a real run.

    python bench/bench_codec.py [--robots 1000] [--tasks 3000] [--records 3000] [--every 3] [--rounds 3]

Records: the first ``--records`` records the lockstep protocol sends in one process on
``bench_scale``'s scenario (``bench_scale.in_process_lockstep(capture=...)``: fleet states as
the delta encoder made them, lookaheads, selections, assignments, task events, ...), every
``--every``-th kept. Then ``mrta_msgs_py.records.encode`` and ``decode`` of every kept record,
with orjson (``records._orjson``, the shipped codec) and with the stdlib json alone
(``records._orjson = None``), alternating in ``--rounds`` rounds (A B A B ...) so that both
see the same machine; CPU time of this thread (``time.thread_time``) per record kind, summed
over the rounds, and the ratio stdlib / orjson. Every decoded record is checked equal to the
bit between the two codecs (and to the record sent) before anything is timed.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from collections import defaultdict

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)


from mrta_msgs_py.records import same_bits  # noqa: E402


def main(argv=None) -> int:
    from bench.bench_scale import in_process_lockstep, scale_scenario
    from mrta_msgs_py import records

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--tasks", type=int, default=3000)
    ap.add_argument("--records", type=int, default=3000)
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default=os.path.join(REPO, "runs", "codec"))
    args = ap.parse_args(argv)
    if records._orjson is None:
        raise SystemExit("orjson is not installed (make setup installs the Makefile DEPS)")
    os.makedirs(args.out, exist_ok=True)
    sc = scale_scenario(args.robots, args.tasks)
    path = os.path.join(args.out, f"{sc.name}.json")
    sc.save(path)
    captured: list = []
    in_process_lockstep(path, "bfo", capture=captured, max_records=args.records)
    corpus = [(k, r) for k, r in captured[::args.every] if k != "log"]
    fast = records._orjson
    texts = {}
    for mode in ("orjson", "stdlib"):
        records._orjson = fast if mode == "orjson" else None
        texts[mode] = [records.encode(k, r) for k, r in corpus]
    records._orjson = fast
    for (k, r), a, b in zip(corpus, texts["orjson"], texts["stdlib"], strict=True):  # each codec reads each text alike
        ra, rb = records.decode(k, a), records.decode(k, b)
        records._orjson = None
        sa, sb = records.decode(k, a), records.decode(k, b)
        records._orjson = fast
        if not (same_bits(ra, rb) and same_bits(ra, sa) and same_bits(ra, sb) and ra == r):
            raise SystemExit(f"{k}: the codecs disagree")
    cpu = defaultdict(float)
    n_kind = defaultdict(int)
    nbytes = defaultdict(int)
    for k, _ in corpus:
        n_kind[k] += 1
    for (k, _), t in zip(corpus, texts["stdlib"], strict=True):
        nbytes[k] += len(t)
    for _ in range(args.rounds):
        for mode in ("stdlib", "orjson"):
            records._orjson = fast if mode == "orjson" else None
            for (k, r), t in zip(corpus, texts[mode], strict=True):
                c0 = time.thread_time()
                records.encode(k, r)
                c1 = time.thread_time()
                records.decode(k, t)
                c2 = time.thread_time()
                cpu[(mode, "encode", k)] += c1 - c0
                cpu[(mode, "decode", k)] += c2 - c1
    records._orjson = fast
    print(f"corpus: {len(corpus)} records (every {args.every}th of the first {len(captured)} of "
          f"{args.robots} robots x {args.tasks} tasks), {args.rounds} rounds; codecs agree to the bit on every record")
    print(f"{'kind':>14} {'n':>5} {'mean kB':>8} {'op':>7} {'stdlib ms':>10} {'orjson ms':>10} {'ratio':>6}")
    tot = defaultdict(float)
    for k in sorted(n_kind, key=lambda k: -nbytes[k]):
        for op in ("encode", "decode"):
            s = cpu[("stdlib", op, k)] / args.rounds / n_kind[k] * 1e3
            o = cpu[("orjson", op, k)] / args.rounds / n_kind[k] * 1e3
            tot[("stdlib", op)] += cpu[("stdlib", op, k)] / args.rounds
            tot[("orjson", op)] += cpu[("orjson", op, k)] / args.rounds
            print(f"{k:>14} {n_kind[k]:5d} {nbytes[k] / n_kind[k] / 1e3:8.1f} {op:>7} {s:10.3f} {o:10.3f} "
                  f"{s / max(o, 1e-12):6.2f}")
    # the task store's fleet snapshot (written at every fleet state: protocol.store set_meta), from
    # the keyframes' columns: stdlib json.dumps as the store called it before, and dumps_plain
    import json

    def snapshot(cols: dict) -> dict:
        out = {k: list(cols[k]) for k in ("id", "x", "y", "soc")}
        return dict(out, failed=list(map(bool, cols["failed"])), removed=[False] * len(cols["id"]))

    snaps = [{"stamp": r["stamp"], "robot_columns": snapshot(r["robot_columns"])}
             for k, r in captured if k == "fleet_state" and "base" not in r and "robot_columns" in r]
    snap_cpu = {"stdlib": 0.0, "orjson": 0.0}
    for _ in range(args.rounds):
        for snap in snaps:
            c0 = time.thread_time()
            json.dumps(snap, sort_keys=True, allow_nan=False)
            c1 = time.thread_time()
            records.dumps_plain(snap)
            snap_cpu["stdlib"] += c1 - c0
            snap_cpu["orjson"] += time.thread_time() - c1
    if snaps:
        s_ms, o_ms = (snap_cpu[m] / args.rounds / len(snaps) * 1e3 for m in ("stdlib", "orjson"))
        print(f"{'store snapshot':>14} {len(snaps):5d} {len(json.dumps(snaps[-1])) / 1e3:8.1f} {'dumps':>7} "
              f"{s_ms:10.3f} {o_ms:10.3f} {s_ms / max(o_ms, 1e-12):6.2f}")
    for op in ("encode", "decode"):
        print(f"{'all':>14} {len(corpus):5d} {'':>8} {op:>7} {tot[('stdlib', op)]:9.2f}s {tot[('orjson', op)]:9.2f}s "
              f"{tot[('stdlib', op)] / max(tot[('orjson', op)], 1e-12):6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
