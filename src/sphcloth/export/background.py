"""A Recorder wrapper that moves the writing onto a thread of its own, behind a bounded queue.

``log_frame`` copies the frame (its arrays may alias device memory that the next steps overwrite: on CPU
``wp.array.numpy()`` is a view) and returns as soon as the queue has room; when the writer falls ``queue_size``
frames behind, the simulation waits (back-pressure, bounded memory). Every call of the wrapped recorder runs on the
writer thread, in order. An error in the writer is raised again in the caller at the next ``log_frame``, ``flush``
or ``end``.
"""

from __future__ import annotations

import queue
import threading

import numpy as np

from ..recorder import Recorder

_STOP = object()


class BackgroundRecorder(Recorder):
    """Runs ``inner.begin/log_frame/flush/end`` on a writer thread.

    Args:
        inner: the recorder that does the writing.
        queue_size: frames that may wait for the writer before ``log_frame`` blocks.
    """

    def __init__(self, inner: Recorder, *, queue_size: int = 4):
        self.inner = inner
        self.queue: queue.Queue = queue.Queue(maxsize=max(1, int(queue_size)))
        self.error: BaseException | None = None
        self.thread: threading.Thread | None = None

    def __repr__(self):
        return f"BackgroundRecorder({self.inner!r})"

    @property
    def modules(self):
        return self.inner.modules

    def prepare(self):
        self.inner.prepare()

    def begin(self, run_info: dict):
        name = f"writer-{type(self.inner).__name__}"
        self.thread = threading.Thread(target=self._work, name=name, daemon=True)
        self.thread.start()
        self._put(self.inner.begin, run_info)

    def log_frame(self, frame: dict):
        self._raise()
        self._put(self.inner.log_frame, {k: np.array(v, copy=True) for k, v in frame.items()})

    def flush(self):
        """Wait until everything queued is written, then flush the inner recorder (e.g. save a USD stage)."""
        inner_flush = getattr(self.inner, "flush", None)
        if inner_flush is not None:
            self._put(inner_flush, None)
        self.queue.join()
        self._raise()

    def end(self):
        if self.thread is None:
            return
        self._put(self.inner.end, None)
        self.queue.put(_STOP)
        self.thread.join()
        self.thread = None
        self._raise()

    def _put(self, method, arg):
        self.queue.put((method, arg))

    def _raise(self):
        if self.error is not None:
            error, self.error = self.error, None
            raise RuntimeError(f"{type(self.inner).__name__} failed: {error}") from error

    def _work(self):
        while True:
            item = self.queue.get()
            try:
                if item is _STOP:
                    return
                method, arg = item
                if self.error is None or method == self.inner.end:
                    if arg is None:
                        method()
                    else:
                        method(arg)
            except BaseException as e:  # kept for the caller's thread
                if self.error is None:
                    self.error = e
            finally:
                self.queue.task_done()
