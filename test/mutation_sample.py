"""Print a seeded random sample of mutmut's mutant names for one module (for a partial
`mutmut run` when the whole module does not fit the time there is): the figures of such a
run are an estimate over the sample, stated with its size and seed (docs/testing.md).

    .venv/bin/mutmut results --all true | python test/mutation_sample.py mrta_ros.core.env 150 0
"""
import random
import sys


def main() -> int:
    prefix, n, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    names = sorted({line.split(":")[0].strip() for line in sys.stdin
                    if line.strip().startswith(prefix + ".")})
    for name in sorted(random.Random(seed).sample(names, min(n, len(names)))):
        print(name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
