import sqlite3, sys
c = sqlite3.connect(sys.argv[1])
for j in sys.argv[2:]:
    d = c.execute("select diff from work_results where job_id like ?", (j + "%",)).fetchone()
    print(j, "\n", "\n".join(l for l in (d[0] or "").splitlines() if l.startswith(("+", "-")) and not l.startswith(("+++", "---"))))
