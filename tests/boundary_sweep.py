"""The boundary sweep (docs/RELIABILITY.md, "Random-call contract"): not a test, a campaign.

Every registered callable of ``test_random_calls.REGISTRY``, every parameter, every odd value
of its kind (0, 1, -1, NaN, inf, huge, empty, wrong dtype / shape / type, ...), the required
arguments valid and the optional ones omitted, on three fixed models (dense S=2 A=2 with d,
sparse S=3 A=1 with d, S=1 A=2 without d). Each call runs in the random-call child process and
is judged by the same contract. Prints a line per callable and one per failing call.

    python tests/boundary_sweep.py [callable ...]      # all of them: about 30 min, 2 cores
"""

import os
import sys
import warnings

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import test_random_calls as T  # noqa: E402

import rcmdp  # noqa: E402


def elements(strategy):
    """The values of a ``sampled_from`` strategy (through hypothesis's lazy wrappers)."""
    s = strategy
    while hasattr(s, "wrapped_strategy") and not hasattr(s, "elements"):
        s = s.wrapped_strategy
    return list(getattr(s, "elements", []))


def models():
    rng = np.random.default_rng(0)
    out = []
    for S, A, sparse, gamma, psi, with_d in [(2, 2, False, 0.9, 0.3, True),
                                             (3, 1, True, 0.5, 0.0, True),
                                             (1, 2, False, 0.0, 2.0, False)]:  # fmt: skip
        P = T._kernel(rng, S, A, sparse)
        d = rng.uniform(-1, 1, (S, A)) if with_d else None
        out.append(rcmdp.RCMDP(P, rng.uniform(-1, 1, (S, A)), gamma, psi, d=d, beta=-1.0))
    return out


def valid(kind, ctx):
    values = elements(kind.valid(ctx))
    return values[0] if values else kind.valid(ctx).example()


def call_args(spec, params, ctx, model, p, value):
    args, kwargs = [], {}
    for q in params:
        kind = spec.kinds.get(q) or T.KINDS.get(q)
        if q == p:
            v = value
        elif q in spec.required or q in spec.keyword or q == "result":
            v = valid(kind, ctx)
        else:
            continue
        if q in spec.required:
            args.append(v)
        else:
            kwargs[q] = v
    if spec.target == "RCMDP#replace":
        kwargs = {}
    if spec.receiver:
        args.insert(0, model)
    return args, kwargs


def main(names):
    warnings.simplefilter("ignore")
    worker, n, failures = T.Worker(), 0, 0
    for mi, model in enumerate(models()):
        ctx = T.Ctx(model, np.random.default_rng(1), "/tmp")
        for name in names:
            spec = T.REGISTRY[name]
            params, allowed = T._parameters(name, spec)
            for p in (q for q in params if q != "result"):
                kind = spec.kinds.get(p) or T.KINDS.get(p)
                for value in elements((kind.odd or T.odd())(ctx)):
                    args, kwargs = call_args(spec, params, ctx, model, p, value)
                    call = f"{spec.target}({T._describe(args, kwargs)})"
                    outcome = worker.call(spec.target, tuple(args), kwargs)
                    n += 1
                    try:
                        T._check(name, spec, allowed, call, outcome, [*args, *kwargs.values()])
                    except BaseException as exc:  # AssertionError or pytest's Failed
                        failures += 1
                        print("FAIL", str(exc).splitlines()[0][:300], "\n    ", call[:300],
                              flush=True)  # fmt: skip
            print("done", mi, name, n, flush=True)
    worker.stop()
    print(f"{n} calls, {failures} failures")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:] or sorted(T.REGISTRY)))
