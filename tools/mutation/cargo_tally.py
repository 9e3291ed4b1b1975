"""Tally cargo-mutants verdicts over several runs of the same code.

A mutant counts as killed (caught or timeout) or unviable when any run says so, as missed
only when every run that tested it missed it, and as untested otherwise.

    python tools/mutation/cargo_tally.py LIST DIR...

LIST is `cargo mutants --list ...` of the tree the runs mutated (one name per line), each DIR an
`--output` directory of a run (its `mutants.out/{caught,timeout,unviable,missed}.txt` are read).
"""

import collections
import sys

RANK = {"missed": 0, "unviable": 1, "timeout": 2, "caught": 3}


def verdicts(dirs):
    out = {}
    for d in dirs:
        for kind in RANK:
            try:
                lines = open(f"{d}/mutants.out/{kind}.txt").read().splitlines()
            except FileNotFoundError:
                continue
            for name in filter(None, map(str.strip, lines)):
                if RANK[kind] >= RANK.get(out.get(name), -1):
                    out[name] = kind
    return out


def main(listing, dirs):
    names = [n for n in map(str.strip, open(listing)) if n]
    got = verdicts(dirs)
    total = collections.Counter()
    per_file = collections.defaultdict(collections.Counter)
    for n in names:
        per_file[n.split(":")[0]][got.get(n, "untested")] += 1
    for f, c in sorted(per_file.items()):
        total.update(c)
        killed, viable = c["caught"] + c["timeout"], c["caught"] + c["timeout"] + c["missed"]
        print(f"{f}: {sum(c.values())} mutants, killed {killed} of {viable} viable, "
              f"unviable {c['unviable']}, untested {c['untested']}")  # fmt: skip
    killed = total["caught"] + total["timeout"]
    viable = killed + total["missed"]
    print(f"all: {sum(total.values())} mutants, killed {killed} of {viable} viable "
          f"({killed / max(viable, 1):.1%}), unviable {total['unviable']}, "
          f"untested {total['untested']}")  # fmt: skip
    for n in names:
        if got.get(n) == "missed":
            print("missed:", n)
    stray = sorted(set(got) - set(names))
    for n in stray:
        print("not in the listing:", n)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
