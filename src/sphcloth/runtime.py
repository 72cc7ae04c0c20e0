"""What a command does on the main thread before it starts any other: Warp initialised (quietly), heavy modules loaded.

Why loading comes first. A C extension whose first import runs on a worker thread can deadlock against an import on
the main thread: seen with ``--export usd``, where the USD writer thread was inside ``dlopen`` of ``pxr/Tf/_tf.so``,
whose static initialisers wait for the GIL, while the main thread held the GIL and waited for the dynamic loader's lock
to import ``unicodedata`` on the way to the progress bar. So every module that any thread of a run
will use is imported here, on the main thread, before the run starts a thread: each ``Recorder`` names its own in
``Recorder.modules`` (and loads its Warp kernels in ``Recorder.prepare``), the run adds its own (``RUN_MODULES``).
``tests/test_robustness.py`` runs the command line under an import audit hook and fails if any module is first
imported on a thread other than the main one.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
import tempfile

RUN_MODULES = (
    # the progress bar and what it imports lazily (tqdm measures text width with unicodedata)
    "tqdm",
    "tqdm.std",
    "tqdm.utils",
    "unicodedata",
    # numpy's savez writes a zip file; json for stats.json
    "zipfile",
    "zlib",
    "json",
    "numpy.lib.format",
)
"""Modules the run loop itself uses after its threads have started."""


def load_modules(names) -> None:
    """Import ``names`` (dotted module names) on the calling thread, the main one."""
    for name in names:
        importlib.import_module(name)


@contextlib.contextmanager
def captured_stderr(show: bool):
    """Run the block with file descriptor 2 sent to a temporary file; print what it caught if ``show``.

    Warp's native library prints its CUDA-driver warning straight to the C stderr, which no Python setting silences.
    """
    if show:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


def init_warp(*, verbose: bool = False) -> None:
    """Initialise Warp on this thread; unless ``verbose``, without its banner, module-load lines or driver warning."""
    import warp as wp

    if not verbose:
        wp.config.log_level = wp.LOG_WARNING
    with captured_stderr(show=verbose):
        wp.init()
