"""One-line refusals of the command line, and the optional extras' import guard.

Every verb refuses bad input the same way: one line on stderr, naming the file,
the key and the reason, exit code 2, nothing written. An adapter whose extra
is not installed raises :class:`MissingExtra`, which the command line turns
into such a line naming the ``pip install`` to run.

Examples
--------
>>> import io, contextlib
>>> buf = io.StringIO()
>>> with contextlib.redirect_stderr(buf):
...     code = refuse("s.toml: gains.k1: must be > 0, got -1")
>>> code, buf.getvalue()
(2, 'formation-sim: s.toml: gains.k1: must be > 0, got -1\\n')
>>> require("a_module_that_does_not_exist", "sweep", "formation-sim sweep")
Traceback (most recent call last):
...
formation.refusal.MissingExtra: formation-sim sweep needs the [sweep] extra: pip install 'formation-tf[sweep]'
"""

import importlib
import os
import sys

__all__ = ["PROG", "MissingExtra", "cluster_problem", "out_folder_problem", "refuse", "require",
           "warn_line"]

PROG = "formation-sim"


class MissingExtra(ImportError):
    """An optional extra that a verb or an adapter needs is not installed."""


def refuse(message):
    """Write ``formation-sim: <message>`` as one line on stderr; return exit code 2."""
    sys.stderr.write(f"{PROG}: {' '.join(str(message).split())}\n")
    return 2


def warn_line(message):
    """Write ``formation-sim: warning: <message>`` as one line on stderr."""
    sys.stderr.write(f"{PROG}: warning: {' '.join(str(message).split())}\n")


def require(module, extra, what):
    """Import ``module``, or raise :class:`MissingExtra` naming ``extra`` for ``what``.

    Only a missing ``module`` (or a package above it) is a missing extra. An
    extra that is installed but fails to import for another reason (one of
    its own dependencies broken) raises its own ``ImportError``, unchanged.
    """
    parts = module.split(".")
    own = {".".join(parts[:k]) for k in range(1, len(parts) + 1)}
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        if exc.name is not None and exc.name not in own:
            raise
        raise MissingExtra(f"{what} needs the [{extra}] extra: "
                           f"pip install 'formation-tf[{extra}]'") from exc


def out_folder_problem(out):
    """Why ``--out out`` cannot be used, as one ``--out: ...`` line, or None.

    A folder that exists, or one that can be created: its nearest existing
    ancestor decides, and must be a writable folder. Nothing is created.

    >>> out_folder_problem(__file__).startswith("--out: ")
    True
    """
    if os.path.exists(out) and not os.path.isdir(out):
        return f"--out: {out} exists and is not a folder"
    probe = os.path.abspath(out)
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe) or not os.access(probe, os.W_OK):
        return f"--out: {out} cannot be created or written ({probe})"
    return None


def cluster_problem(workers, scheduler):
    """Why ``--workers`` / ``--scheduler`` cannot be used together or as given, or None.

    >>> cluster_problem(0, None)
    '--workers: must be an integer >= 1, got 0'
    """
    if scheduler is not None and workers is not None:
        return "--scheduler: give --workers or --scheduler, not both"
    if workers is not None and workers < 1:
        return f"--workers: must be an integer >= 1, got {workers}"
    return None
