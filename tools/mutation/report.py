"""Scores of the sampled (non-skipped) mutants, with a 95% Wilson interval, and the survivors."""
import math, os, sys
from cosmic_ray.work_db import use_db, WorkDB
from cosmic_ray.work_item import WorkerOutcome, TestOutcome

def wilson(k, n, z=1.959964):
    if n == 0: return (float('nan'),) * 2
    p = k / n; d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d; h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return c - h, c + h

verbose = "-v" in sys.argv
tot = [0, 0, 0, 0]
for path in [a for a in sys.argv[1:] if a != "-v"]:
    with use_db(path, WorkDB.Mode.open) as db:
        items = {it.job_id: it for it in db.work_items}
        res = dict(db.results)
    gone = [j for j, r in res.items() if r.worker_outcome == WorkerOutcome.SKIPPED
            and (r.output or "").startswith("gone")]
    skipped = sum(r.worker_outcome == WorkerOutcome.SKIPPED for r in res.values())
    run = {j: r for j, r in res.items() if r.worker_outcome != WorkerOutcome.SKIPPED}
    pending = len(items) - len(res)
    killed = [j for j, r in run.items() if r.test_outcome == TestOutcome.KILLED]
    surv = [j for j, r in run.items() if r.test_outcome == TestOutcome.SURVIVED]
    inc = [j for j, r in run.items() if r.test_outcome == TestOutcome.INCOMPETENT]
    lo, hi = wilson(len(killed), len(killed) + len(surv))
    print(f"{path}: {len(items)} mutants, sample run {len(run)} (+{pending} pending), killed "
          f"{len(killed)}, survived {len(surv)}, incompetent {len(inc)}, gone with a fix {len(gone)}; "
          f"score {len(killed)}/{len(killed)+len(surv)} Wilson95 [{lo:.2f}, {hi:.2f}]")
    for x, v in zip(range(4), (len(killed), len(surv), len(inc), pending)): tot[x] += v
    if verbose:
        for j in sorted(surv, key=lambda j: items[j].mutations[0].start_pos):
            m = items[j].mutations[0]
            src = open(os.path.join(os.environ.get("ORIG_SRC", "."), str(m.module_path))).read().splitlines()[m.start_pos[0] - 1].strip()
            print(f"  SURV {j} {m.module_path.name}:{m.start_pos[0]}:{m.start_pos[1]} {m.operator_name} occ{m.occurrence} | {src}")
        for j in inc:
            m = items[j].mutations[0]
            print(f"  INC {j} {m.module_path.name}:{m.start_pos[0]} {m.operator_name}")
k, s = tot[0], tot[1]
lo, hi = wilson(k, k + s)
print(f"TOTAL killed {k}, survived {s}, incompetent {tot[2]}, pending {tot[3]}: {k}/{k+s} Wilson95 [{lo:.3f}, {hi:.3f}]")
