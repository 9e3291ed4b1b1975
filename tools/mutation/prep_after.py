"""A session for the "after" run: the sampled survivors of a "before" session made pending
again, their positions moved to the current source (matched by the line's text, nearest to
the old row); a survivor whose line is gone from the source is reported and left out."""
import shutil, sqlite3, sys
before, after, orig_src, new_src = sys.argv[1:5]
shutil.copy(before, after)
c = sqlite3.connect(after)
old = open(orig_src).read().splitlines()
new = open(new_src).read().splitlines()
pending = [j for (j,) in c.execute(
    "select job_id from work_items where job_id not in (select job_id from work_results)")]
surv = [j for (j,) in c.execute("select job_id from work_results where test_outcome='SURVIVED' "
                                "and worker_outcome != 'SKIPPED'")]  # gone ones are skipped
gone = []
for j in surv:
    row, end = c.execute("select start_pos_row, end_pos_row from mutation_specs where job_id=?", (j,)).fetchone()
    text = old[row - 1]
    cands = [i + 1 for i, t in enumerate(new) if t == text]
    if not cands:
        gone.append((j, row, text.strip())); continue
    nrow = min(cands, key=lambda i: abs(i - row))
    c.execute("update mutation_specs set start_pos_row=?, end_pos_row=? where job_id=?",
              (nrow, end + nrow - row, j))
    c.execute("delete from work_results where job_id=?", (j,))
for j, row, text in gone:  # no longer in the code: not re-run
    c.execute("update work_results set worker_outcome='SKIPPED', output=? where job_id=?",
              ("gone: " + text, j))
for j in pending:  # not reached in the before run's time bound: out of the sample
    c.execute("insert into work_results (worker_outcome, output, test_outcome, diff, job_id) "
              "values ('SKIPPED', 'not reached', NULL, NULL, ?)", (j,))
c.commit()
print(f"{after}: {len(surv)} survivors, {len(surv) - len(gone)} pending again, "
      f"{len(pending)} not reached before (left out), gone: {gone}")
