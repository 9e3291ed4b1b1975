"""Uniform sample of the non-annotation mutants of one cosmic-ray session (seed fixed); the
rest are marked SKIPPED. Annotation mutants are counted (equivalent: never evaluated under
`from __future__ import annotations`)."""
import ast, random, sys
from cosmic_ray.work_db import use_db, WorkDB
from cosmic_ray.work_item import WorkResult, WorkerOutcome

db_path, source, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
tree = ast.parse(open(source).read())
spans = []
for node in ast.walk(tree):
    anns = []
    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
        a = node.args
        anns = [x.annotation for x in a.posonlyargs + a.args + a.kwonlyargs + [a.vararg, a.kwarg]
                if x is not None and x.annotation is not None] + ([node.returns] if node.returns else [])
    elif isinstance(node, ast.AnnAssign):
        anns = [node.annotation]
    spans += [((x.lineno, x.col_offset), (x.end_lineno, x.end_col_offset)) for x in anns]

def in_annotation(m):
    return any(lo <= tuple(m.start_pos) and tuple(m.end_pos) <= hi for lo, hi in spans)

with use_db(db_path, WorkDB.Mode.open) as db:
    items = sorted(db.work_items, key=lambda it: (tuple(it.mutations[0].start_pos),
                   it.mutations[0].operator_name, it.mutations[0].occurrence))
    ann = [it for it in items if in_annotation(it.mutations[0])]
    rest = [it for it in items if not in_annotation(it.mutations[0])]
    chosen = set(it.job_id for it in random.Random(0).sample(rest, min(n, len(rest))))
    for it in items:
        if it.job_id not in chosen:
            db.set_result(it.job_id, WorkResult(worker_outcome=WorkerOutcome.SKIPPED))
    print(f"{db_path}: {len(items)} mutants, {len(ann)} in annotations, {len(rest)} others, "
          f"{len(chosen)} sampled")
