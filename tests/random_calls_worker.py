"""The child process of tests/test_random_calls.py: runs calls sent by the parent, one at a
time, and reports how each ended. A crash (abort, segfault, out-of-memory abort) kills only
this process; the parent sees the pipe close and fails the test with the call that did it.

Protocol (binary pipes): the parent writes a pickled ``(target, args, kwargs)`` framed by an
8-byte length; the child answers with a pickled ``("ok", type name)`` or
``("raised", exception type name, message)``. ``target`` is a dotted path resolved from
``rcmdp`` (``"RCMDP#solve"`` calls ``args[0].solve(*args[1:], **kwargs)``).
"""

from __future__ import annotations

import os
import pickle
import struct
import sys
import warnings

# Results do not depend on the thread count; one thread keeps the shared machine quiet.
os.environ.setdefault("RAYON_NUM_THREADS", "1")


def stop_at_once(k, record):
    """A training callback that stops after the first record (picklable by reference)."""
    return True


def never_stop(k, record):
    return None


def resolve(target: str):
    """The callable named by ``target``: ``rcmdp`` attributes, ``Sampler``, ``train[alg]``."""
    import rcmdp
    import rcmdp.sampler

    if target.startswith("train["):
        return rcmdp.train
    head, *rest = target.split(".")
    obj = rcmdp.sampler.Sampler if head == "Sampler" else getattr(rcmdp, head)
    for part in rest:
        obj = getattr(obj, part)
    return obj


def run(target: str, args: tuple, kwargs: dict):
    """``(True, result)`` or ``(False, exception)``. ``"RCMDP#solve"`` is an instance method:
    its receiver is ``args[0]`` (for ``"Sampler#..."``, the model of the sampler)."""
    if target == "abort":  # the harness's own test: a crash must be reported, not lost
        os.abort()
    try:
        if "#" in target:
            cls, method = target.split("#")
            receiver = args[0]
            if cls == "Sampler":  # a Sampler holds core state: built here, from its model
                from rcmdp.sampler import Sampler

                receiver = Sampler(receiver)
            out = getattr(receiver, method)(*args[1:], **kwargs)
        else:
            out = resolve(target)(*args, **kwargs)
    except Exception as exc:  # every exception is reported; the parent judges it
        return False, exc
    return True, out


def _read(stream, n):
    data = stream.read(n)
    if len(data) < n:
        raise EOFError
    return data


def main() -> None:
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    # Stray prints of the library must not corrupt the protocol.
    sys.stdout = sys.stderr
    warnings.simplefilter("ignore")
    import rcmdp  # noqa: F401  (import once, before the first call is timed)

    while True:
        try:
            (size,) = struct.unpack("<Q", _read(stdin, 8))
            target, args, kwargs = pickle.loads(_read(stdin, size))
        except EOFError:
            return
        ok, out = run(target, args, kwargs)
        reply = ("ok", type(out).__name__) if ok else ("raised", type(out).__name__, str(out))
        payload = pickle.dumps(reply)
        stdout.write(struct.pack("<Q", len(payload)) + payload)
        stdout.flush()


if __name__ == "__main__":
    main()
