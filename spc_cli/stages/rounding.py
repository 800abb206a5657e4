"""The rounding probe's second numeric path: a worker process whose BLAS runs another kernel.

A result reproduces on another machine only if it does not depend on the rounding of this one. The refine
stage reruns every method from a start perturbed by 1e-12 (relative) *and* under another OpenBLAS kernel
(``OPENBLAS_CORETYPE``, read when the library loads, hence a process of its own): every matrix product of the
rerun rounds differently, at every evaluation, as it would on another CPU or BLAS build; the evaluate stage
evaluates every controller again there, at that rerun's θ. This module only starts, feeds and stops that process;
what it runs is the stages' own probes.
"""

from __future__ import annotations

import os
import pickle
import platform
import signal
import subprocess
import sys
import tempfile
from typing import IO

from threadpoolctl import threadpool_info

from ..errors import NumericalError

__all__ = ["OtherRounding", "Pending", "blas_kernels", "other_kernel", "serve"]

#: OpenBLAS kernels every CPU of an architecture runs, in order of preference: the probe takes the first one
#: that is not this process's own (x86-64: SSE3 and SSE4.2 kernels; 64-bit ARM: the generic ARMv8 one)
_BASELINE_KERNELS = {"x86_64": ("Prescott", "Nehalem"), "AMD64": ("Prescott", "Nehalem"), "aarch64": ("ARMV8",)}
#: how OpenBLAS names a kernel it runs (``threadpool_info``'s architecture) where that differs from the
#: ``OPENBLAS_CORETYPE`` that selects it
_REPORTED_AS = {"Prescott": "Katmai"}


def blas_kernels() -> list[str]:
    """The kernels of numpy's and scipy's BLAS in this process (``[]`` where none reports one, e.g. MKL)."""
    import numpy  # noqa: F401  (loads the libraries whose kernels are asked for)
    import scipy.linalg  # noqa: F401

    return sorted({str(i.get("architecture")) for i in threadpool_info() if i.get("internal_api") == "openblas"})


def other_kernel() -> str | None:
    """An OpenBLAS kernel other than this process's, for this CPU's architecture; None where there is none."""
    own = set(blas_kernels())
    if not own:
        return None
    for kernel in _BASELINE_KERNELS.get(platform.machine(), ()):
        if kernel not in own and _REPORTED_AS.get(kernel, kernel) not in own:
            return kernel
    return None


def _read_message(stream):
    """One length-prefixed pickle from a binary stream (None at its end)."""
    head = stream.read(8)
    if len(head) < 8:
        return None
    size = int.from_bytes(head, "little")
    return pickle.loads(stream.read(size))


def _write_message(stream, message) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(len(data).to_bytes(8, "little") + data)
    stream.flush()


def serve() -> None:
    """The worker's loop: read ``(sys.path, function, args)``, call the function with the parent's import path
    (a plugin's folder included), write ``("ok", result)`` or ``("error", text)``."""
    # the parent answers SIGINT and SIGTERM and stops this worker itself: no second traceback from here
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    requests, replies = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # anything the called code prints must not corrupt the replies
    while (request := _read_message(requests)) is not None:
        path, fn, args = request
        sys.path[:] = path
        try:
            _write_message(replies, ("ok", fn(*args)))
        except Exception as exc:  # noqa: BLE001 - the parent raises it, with the worker's message
            _write_message(replies, ("error", f"{type(exc).__name__}: {exc}"))


def _import_path() -> list[str]:
    return [p for p in sys.path if isinstance(p, str)]


class Pending:
    """A call :meth:`OtherRounding.submit` started in the worker: :meth:`result` waits for its value (once).
    ``failed``: the call could not start (the worker stopped as it started); ``result`` raises it."""

    def __init__(self, owner: OtherRounding, failed: NumericalError | None = None):
        self._owner = owner
        self.broken = False  # the request could not be sent: the worker had stopped
        self._taken = failed is not None
        self._value: object = None
        self._error = failed

    def result(self):
        """The call's value, waited for (once: kept after, as is a failure); NumericalError where the worker failed."""
        if not self._taken:
            self._taken = True
            try:
                self._value = self._owner._reply(self)
            except NumericalError as exc:
                self._error = exc
        if self._error is not None:
            raise self._error
        return self._value


class OtherRounding:
    """One worker process under another BLAS kernel, started on first use and stopped with :meth:`close`.

    ``run(fn, *args)`` calls the module-level function ``fn`` there and returns its result; ``submit(fn, *args)``
    starts that call and returns at once (:class:`Pending`), so that the worker computes while this process does
    its own run of the same work (the probe then costs the longer of the two, not their sum). The worker is a
    fresh interpreter (``python -P -c``) on this process's import path, running :func:`serve` (not a
    multiprocessing child, which re-imports the caller's main script and cannot start from a daemon process such
    as a Dask worker); a signal to this process ends the wait at once, and ``close`` then stops the worker. :attr:`path` says how the worker's rounding differs (the
    same kernel where this machine has no other, e.g. under MKL).
    """

    def __init__(self) -> None:
        self.kernel = other_kernel()
        self._process: subprocess.Popen | None = None
        self._errors: IO[bytes] | None = None
        self._path = ""
        self._pending: Pending | None = None

    @property
    def path(self) -> str:
        """How the worker's numeric path differs from this process's (the worker starts if it has not)."""
        if self._process is None:
            self._start()
        return self._path

    def _start(self) -> None:
        env = dict(os.environ)
        if self.kernel:
            env["OPENBLAS_CORETYPE"] = self.kernel  # read as the library loads: hence a process of its own
        self._errors = tempfile.TemporaryFile()
        # -P: nothing of the working directory first on the path; the parent's path instead, so that the worker
        # imports the very package (and plugins) this process runs, not a checkout in the working directory
        boot = f"import sys; sys.path[:0] = {_import_path()!r}; from {__name__} import serve; serve()"
        self._process = subprocess.Popen(
            [sys.executable, "-P", "-c", boot],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._errors,
            env=env,
        )
        own, theirs = blas_kernels(), self.run(blas_kernels)
        if theirs and theirs != own:
            self._path = f"BLAS kernel {'/'.join(theirs)} instead of {'/'.join(own)}"
        else:
            self._path = f"the same BLAS kernel ({'/'.join(own) or 'unnamed'}): no other one on this machine"

    def submit(self, fn, *args) -> Pending:
        """Start ``fn(*args)`` in the worker and return at once: the worker computes while this process goes on,
        and :meth:`Pending.result` waits for its reply (or raises the worker's failure, its start's included). One
        call at a time: a second before the first's result
        was taken is an error (the worker answers in order, and each reply must reach the call that asked)."""
        if self._pending is not None:
            raise RuntimeError("the rounding probe's worker is still computing the previous call")
        if self._process is None:
            try:
                self._start()
            except NumericalError as exc:  # the worker stopped as it started: the call fails where it is taken
                return Pending(self, failed=exc)
        pending = self._pending = Pending(self)  # in flight from here: a reply, if any, is this call's
        try:
            _write_message(self._worker().stdin, (_import_path(), fn, args))
        except BrokenPipeError:
            pending.broken = True
        return pending

    def run(self, fn, *args):
        """``fn(*args)`` in the worker, waited for: :meth:`submit` and its result."""
        return self.submit(fn, *args).result()

    def _reply(self, pending: Pending):
        """The reply to ``pending`` (the one call in flight), or NumericalError with the worker's last words."""
        if pending is not self._pending:
            raise RuntimeError("this call's worker was stopped, or its reply was taken already")
        self._pending = None
        reply = None if pending.broken else _read_message(self._worker().stdout)
        if reply is None:
            errors = self._errors
            last = ["no message"]
            if errors is not None:
                errors.seek(0)
                last = errors.read().decode(errors="replace").strip().splitlines()[-1:] or last
            raise NumericalError(f"the rounding probe's worker process stopped: {last[0]}")
        status, value = reply
        if status != "ok":
            raise NumericalError(f"the rounding probe's worker process failed: {value}")
        return value

    def _worker(self) -> subprocess.Popen:
        if self._process is None:  # a bug, not data: every call starts the worker first
            raise RuntimeError("the rounding probe's worker is not running")
        return self._process

    def close(self) -> None:
        """Stop the worker (a call in flight is abandoned: its result is never read)."""
        self._pending = None
        if self._process is not None:
            self._process.kill()
            self._process.wait()
            self._process = None
        if self._errors is not None:
            self._errors.close()
            self._errors = None
