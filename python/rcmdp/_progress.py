"""Progress bars: tqdm's ``tqdm.auto`` (a widget in notebooks, a text bar on terminals).

``progress=None`` (every caller's default) shows a bar only where someone watches: stderr is a
terminal, or the code runs in a Jupyter kernel. ``False`` silences it, ``True`` forces it (to
stderr). A silenced bar is tqdm's own no-op (``disable=True``), so callers need no branches.
"""

from __future__ import annotations

import sys


def _in_notebook() -> bool:
    # Only look if IPython is already loaded: importing it here would cost ~0.5 s for nothing.
    ipython = sys.modules.get("IPython")
    if ipython is None:
        return False
    shell = getattr(ipython, "get_ipython", lambda: None)()
    return type(shell).__name__ == "ZMQInteractiveShell"


def enabled(progress) -> bool:
    """Whether a bar is shown for the caller's ``progress`` argument (None, True or False)."""
    if progress is None:
        stderr = sys.stderr
        return bool(stderr is not None and stderr.isatty()) or _in_notebook()
    if not isinstance(progress, bool):
        raise TypeError(f"progress: expected None, True or False, got {progress!r}")
    return progress


def bar(total: int, desc: str, progress, unit: str = "it"):
    """A ``tqdm.auto.tqdm`` bar over ``total`` steps (disabled unless :func:`enabled`)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled(progress), file=sys.stderr)
