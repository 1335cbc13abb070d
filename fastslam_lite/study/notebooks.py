"""Notebooks as functions: their ``parameters`` cell, ``--set`` values, papermill execution.

* :func:`parameters_cell`, :func:`notebook_parameters` - the one cell tagged ``parameters`` and its
  ``name = literal`` defaults, read without running anything;
* :func:`parse_value`, :func:`parse_assignments` - ``--set PARAM=VALUE`` items as Python values;
* :func:`execute_notebook` - one papermill run in a ``python3`` kernel that talks over private Unix
  sockets (:data:`KERNEL_NAME`, :data:`KERNEL_START_TIMEOUT`, :data:`KERNEL_ENV_DROP`);
* :class:`KernelSession` - the same in one kernel kept alive and reset between notebooks (a sweep
  worker's: no kernel start and no imports per configuration);
* :func:`execute_to` - the same, written atomically, with a cell's error returned rather than raised.

Nothing here knows what a study or a run set is; the sweep's other rooms decide which notebook runs
with which parameters.  Executed notebooks become HTML pages in :mod:`fastslam_lite.study.pages`.
"""

from __future__ import annotations

import ast
import contextlib
import os
import tempfile
from pathlib import Path

from fastslam_lite.errors import ConfigError
from fastslam_lite.files import atomic_target

KERNEL_NAME = "python3"
#: Seconds papermill waits for a kernel to start.
KERNEL_START_TIMEOUT = 120
#: Seconds a worker's kernel is given to exit when it is stopped: SIGTERM after half, SIGKILL
#: after all of them.
KERNEL_EXIT_WAIT = 0.2
#: Environment variables that a kernel must not inherit from its worker process.  Dask's nanny
#: sets ``MALLOC_TRIM_THRESHOLD_=65536`` for its workers (``distributed.nanny.pre-spawn-environ``);
#: in a kernel it makes glibc hand every large temporary array back to the system at once, which
#: slowed the filter by 60 % (4.6 s -> 7.3 s for one configuration of 10 seeds).
KERNEL_ENV_DROP = ("MALLOC_TRIM_THRESHOLD_",)
#: Whether papermill writes the output notebook at every cell's start and end.  It need not: it
#: writes it once at the end, and on a cell's error before raising.  A configuration notebook was
#: written 39 times, about 0.2 s of a thesis notebook's 3.5 s (measured interleaved, one kernel).
SAVE_EVERY_CELL = False


# --------------------------------------------------------------------------- the parameters cell


def parameters_cell(nb):
    """The one code cell tagged ``parameters`` of a notebook (``ValueError`` unless exactly one)."""
    cells = [c for c in nb.cells if "parameters" in c.get("metadata", {}).get("tags", [])]
    if len(cells) != 1:
        raise ValueError(f"a notebook needs exactly one cell tagged 'parameters', found {len(cells)}")
    return cells[0]


def notebook_parameters(path) -> dict:
    """Names and default values of a notebook's ``parameters`` cell, in order.

    The cell may hold only ``name = literal`` lines (comments allowed); the defaults are read with
    :func:`ast.literal_eval`, without running anything.

    Raises
    ------
    ConfigError
        For a notebook that cannot be read, or whose parameters cell is missing or not plain literals.
    """
    import nbformat

    path = Path(path)
    try:
        nb = nbformat.read(path, as_version=4)
    except (OSError, ValueError) as e:
        raise ConfigError(f"notebook: cannot read {str(path)!r} ({e})") from None
    try:
        source = parameters_cell(nb).source
    except ValueError as e:
        raise ConfigError(f"notebook: {path.name}: {e}") from None
    params = {}
    for node in ast.parse(source).body:
        target = node.targets[0] if isinstance(node, ast.Assign) and len(node.targets) == 1 else getattr(node, "target", None)
        if not isinstance(target, ast.Name) or getattr(node, "value", None) is None:
            raise ConfigError(f"notebook: {path.name}: the parameters cell may hold only `name = literal` "
                              f"lines, found {ast.unparse(node)!r}")
        try:
            params[target.id] = ast.literal_eval(node.value)
        except ValueError:
            raise ConfigError(f"notebook: {path.name}: parameter {target.id} must be a plain literal, "
                              f"got {ast.unparse(node.value)!r}") from None
    return params


def parse_value(text: str):
    """A ``--set`` value: a Python literal (``0.3``, ``None``, ``['counter']``), else the text itself.

    ``nan``, ``inf`` and ``-inf`` become floats (so that they can be refused by name).
    """
    text = text.strip()
    if text.lower() in ("nan", "inf", "+inf", "-inf"):
        return float(text)
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return text


def parse_assignments(items) -> dict:
    """``['a=1', 'b=x']`` -> ``{'a': 1, 'b': 'x'}`` (:func:`parse_value`); malformed items are refused."""
    out = {}
    for item in items or ():
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name.isidentifier():
            raise ConfigError(f"--set: expected PARAM=VALUE, got {item!r}")
        if name in out:
            raise ConfigError(f"--set {name}: given more than once")
        out[name] = parse_value(text)
    return out


# --------------------------------------------------------------------------- execution


def _kernel_manager_class(socket_dir):
    """A kernel manager whose kernel talks over Unix sockets in ``socket_dir`` instead of TCP ports.

    Parallel kernels then never race for ports, and no kernel warns about unencrypted TCP.  The
    socket folder must be private to one kernel (jupyter_client numbers the sockets 1..5 within
    it).  Falls back to TCP (the default manager) when the path is too long for a socket name.
    """
    from jupyter_client.manager import AsyncKernelManager
    from traitlets import CaselessStrEnum, Unicode

    prefix = str(Path(socket_dir) / "kernel")
    if len(prefix) > 90:  # Linux allows 107 bytes in a socket name; the suffix is "-<n>"
        return AsyncKernelManager

    class IPCKernelManager(AsyncKernelManager):
        transport = CaselessStrEnum(["tcp", "ipc"], default_value="ipc", config=True)
        ip = Unicode(prefix, config=True)

    return IPCKernelManager


def execute_notebook(input_path, output_path, parameters: dict, cwd) -> None:
    """Execute a notebook with papermill, its ``parameters`` injected, its kernel started in ``cwd``.

    Raises
    ------
    papermill.exceptions.PapermillExecutionError
        When a cell raises (the executed notebook, with the error, is at ``output_path``).
    Exception
        Anything else (a kernel that does not start or dies) as papermill raises it.
    """
    import papermill as pm

    for name in KERNEL_ENV_DROP:  # the kernel inherits this process's environment
        os.environ.pop(name, None)

    with tempfile.TemporaryDirectory(prefix="fastslam-lite-kernel-") as sockets:
        pm.execute_notebook(str(input_path), str(output_path), parameters=parameters, kernel_name=KERNEL_NAME,
                            progress_bar=False, log_output=False, cwd=str(cwd), start_timeout=KERNEL_START_TIMEOUT,
                            kernel_manager_class=_kernel_manager_class(sockets),
                            request_save_on_cell_execute=SAVE_EVERY_CELL)


class KernelSession:
    """One Jupyter kernel kept alive for many notebook executions: a sweep worker's kernel.

    Starting a kernel and importing the package (pandas, matplotlib, numba and the cached filter
    kernels) costs about 2.5 s, more than the filter itself takes for a configuration.  A worker
    therefore keeps one kernel and, before each notebook, resets it to a fresh state: the user
    namespace is cleared (``%reset -f``), figures are closed and the working folder is set, so a
    notebook sees no variable of the previous one.  What survives is what should: imported modules,
    compiled numba code and the read-only caches of the package (the true path of a layout).
    Results cannot differ from a fresh kernel's, since every number is a function of the notebook's
    parameters alone (seeded streams); the tests compare both.

    A kernel that died is replaced by a new one at the next :meth:`execute`.
    """

    RESET = ("get_ipython().run_line_magic('reset', '-f')\n"
             "import os as _os, sys as _sys\n"
             "if 'matplotlib.pyplot' in _sys.modules: _sys.modules['matplotlib.pyplot'].close('all')\n"
             "_os.chdir({cwd!r})\n"
             "del _os, _sys\n")

    def __init__(self):
        self._km = None
        self._sockets = None

    def _kernel(self, cwd):
        from jupyter_client.manager import KernelManager

        if self._km is not None and self._km.is_alive():
            return self._km
        self.shutdown()
        for name in KERNEL_ENV_DROP:
            os.environ.pop(name, None)
        self._sockets = tempfile.TemporaryDirectory(prefix="fastslam-lite-kernel-")
        prefix = str(Path(self._sockets.name) / "kernel")
        # Unix sockets as in execute_notebook; TCP when the path is too long for a socket name.
        traits = {"transport": "ipc", "ip": prefix} if len(prefix) <= 90 else {}
        km = KernelManager(kernel_name=KERNEL_NAME, **traits)
        km.start_kernel(cwd=str(cwd))
        self._km = km
        return km

    def execute(self, input_path, output_path, parameters: dict, cwd) -> None:
        """:func:`execute_notebook` in this session's kernel, reset first; same errors."""
        import papermill as pm

        km = self._kernel(cwd)
        # The reset goes over the shell channel alone and waits for its reply: the shell queues a
        # request until the kernel is up, so no wait_for_ready (which flushes IOPub for 0.2 s) and
        # no IOPub subscription, which could miss the reply's idle status if it joined late.
        kc = km.client()
        kc.start_channels(iopub=False, stdin=False, hb=False)
        try:
            reply = _shell_reply(kc, kc.execute(self.RESET.format(cwd=str(cwd)), silent=True, store_history=False,
                                                allow_stdin=False), KERNEL_START_TIMEOUT)
            if reply["content"]["status"] != "ok":
                raise RuntimeError(f"resetting the worker's kernel failed: {reply['content'].get('evalue')}")
        finally:
            kc.stop_channels()
        pm.execute_notebook(str(input_path), str(output_path), parameters=parameters, kernel_name=KERNEL_NAME,
                            progress_bar=False, log_output=False, start_timeout=KERNEL_START_TIMEOUT,
                            engine_name=_reused_kernel_engine(), km=km, request_save_on_cell_execute=SAVE_EVERY_CELL)

    def shutdown(self):
        """Stop the kernel (if any) and remove its socket folder.

        ``finish_shutdown`` with no request: SIGTERM after half of :data:`KERNEL_EXIT_WAIT`
        seconds, SIGKILL after the other half (a shutdown request would let it exit cleanly, in
        0.5 s, but the kernel has nothing to save).  Not ``shutdown_kernel``: that interrupts the
        kernel first (SIGINT), and an idle ipykernel that handles the signal before it is killed
        logs ``ERROR | KeyboardInterrupt caught in kernel`` into the sweep's output."""
        if self._km is not None:
            with contextlib.suppress(Exception):
                self._km.finish_shutdown(waittime=KERNEL_EXIT_WAIT)
            with contextlib.suppress(Exception):
                if self._km.is_alive():
                    self._km.shutdown_kernel(now=True)
                self._km.cleanup_resources()
            self._km = None
        if self._sockets is not None:
            self._sockets.cleanup()
            self._sockets = None


def _shell_reply(kc, msg_id: str, timeout: float) -> dict:
    """The shell channel's reply to request ``msg_id`` (other replies skipped); ``RuntimeError``
    when none comes within ``timeout`` seconds."""
    import queue
    import time

    deadline = time.monotonic() + timeout
    while True:
        try:
            msg = kc.get_shell_msg(timeout=max(deadline - time.monotonic(), 0.0))
        except queue.Empty:
            raise RuntimeError(f"the worker's kernel did not answer within {timeout:g} s") from None
        if msg["parent_header"].get("msg_id") == msg_id:
            return msg


def _reused_kernel_engine() -> str:
    """Register (once) and name papermill's engine for a kernel the caller owns.

    papermill's default engine hands a given kernel manager to its notebook client, which then
    leaves the kernel running (it does not own it) but also leaves its own client's channels open;
    this engine closes them after each notebook.
    """
    from papermill.clientwrap import PapermillNotebookClient
    from papermill.engines import NBClientEngine, papermill_engines

    name = "fastslam_lite_reused_kernel"
    if name in papermill_engines._engines:
        return name

    class ReusedKernelEngine(NBClientEngine):
        @classmethod
        def execute_managed_notebook(cls, nb_man, kernel_name, log_output=False, stdout_file=None,
                                     stderr_file=None, start_timeout=60, execution_timeout=None, km=None, **kwargs):
            client = PapermillNotebookClient(nb_man, km=km, kernel_name=kernel_name, timeout=execution_timeout,
                                             startup_timeout=start_timeout, log_output=log_output,
                                             stdout_file=stdout_file, stderr_file=stderr_file)
            try:
                return client.execute()
            finally:
                if client.kc is not None:
                    client.kc.stop_channels()

    papermill_engines.register(name, ReusedKernelEngine)
    return name


def cell_error(e) -> str:
    """A one-line description of a :class:`~papermill.exceptions.PapermillExecutionError`."""
    return f"cell {e.exec_count}: {e.ename}: {e.evalue}"


def execute_to(notebook, output, parameters: dict, cwd) -> str | None:
    """Execute ``notebook`` on this machine into ``output``, written atomically.

    Returns None on success, else the error of the cell that raised (the executed notebook is kept
    with it).
    """
    from papermill.exceptions import PapermillExecutionError

    error = None
    with atomic_target(output, suffix=".ipynb") as tmp:
        try:
            execute_notebook(notebook, tmp, parameters, cwd)
        except PapermillExecutionError as e:
            error = cell_error(e)
    return error

