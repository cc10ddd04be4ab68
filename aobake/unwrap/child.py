"""Run GIL-holding C extension calls (xatlas) in forked child processes: interruptible, and on
several cores at once."""

from __future__ import annotations

import threading

from ..errors import BackendError
from ..exchange.atomic import deferred_signals

_IN_CHILD = False  # set in a child forked by run_in_children
_KEPT: list = []  # objects a child keeps until it exits (keep_until_exit)


def keep_until_exit(obj) -> None:
    """In a forked child, keep `obj` referenced until the child exits, which it does with
    os._exit (multiprocessing's fork start), so its destructor never runs; elsewhere nothing.

    xatlas's TaskScheduler can hang in its destructor: ~TaskScheduler sets a worker's wakeup flag
    and notifies its condition variable without holding the worker's mutex, so a worker between
    its predicate check and its wait misses the notice and join() waits for ever (xatlas.cpp,
    TaskScheduler::workerThread). A child hung there had not yet sent its atlas, so the parent
    waited too: make test hung twice in four runs on this 2-core machine."""
    if _IN_CHILD:
        _KEPT.append(obj)


def can_fork() -> bool:
    """Whether children can be forked here: the main thread of a non-daemonic process (a daemonic
    Dask worker may not have children) on a platform with fork."""
    import multiprocessing

    return (threading.current_thread() is threading.main_thread() and not multiprocessing.current_process().daemon
            and "fork" in multiprocessing.get_all_start_methods())


def run_interruptibly(fn, *args, what: str = "worker"):
    """fn(*args) in a forked child process, so that the main thread can honour Ctrl-C and SIGTERM
    within a fraction of a second while a C extension that holds the GIL runs: the child is
    killed and the interrupt raised. A child that dies (a crash in the extension) is a
    BackendError. Runs fn in this process where a child cannot be forked (see can_fork)."""
    if not can_fork():
        return fn(*args)
    return run_in_children(fn, [args], 1, what=what)[0]


def run_in_children(fn, tasks: list[tuple], workers: int, what: str = "worker") -> list:
    """[fn(*task) for task in tasks], the tasks shared among `workers` forked children (child k
    runs tasks k, k + workers, ...), results in task order whatever the order they finish in.

    The children inherit the parent's memory (fork), so a task's arguments are never pickled;
    only results travel, through one pipe per child. Interrupts and dead children as in
    run_interruptibly: every child is killed and the error raised. Runs in this process where
    children cannot be forked.
    """
    if not can_fork():
        return [fn(*task) for task in tasks]
    import multiprocessing

    ctx = multiprocessing.get_context("fork")
    workers = max(1, min(workers, len(tasks)))
    shares = [list(range(k, len(tasks), workers)) for k in range(workers)]
    children, pipes = [], []
    try:
        for share in shares:
            receive, send = ctx.Pipe(duplex=False)
            child = ctx.Process(target=_child_main, args=(send, _run_share, (fn, [tasks[i] for i in share])),
                                daemon=True)
            with deferred_signals():  # a signal during fork() would land in an at-fork hook, which swallows it
                child.start()
            send.close()
            children.append(child)
            pipes.append(receive)
        results: list = [None] * len(tasks)
        for share, value in zip(shares, _collect(children, pipes, what)):
            for i, result in zip(share, value):
                results[i] = result
        for child in children:
            child.join(5)  # they have sent their results and are exiting
        return results
    finally:
        for child in children:
            if child.is_alive():
                child.kill()
            child.join()
        for receive in pipes:
            receive.close()


def _run_share(fn, tasks: list[tuple]) -> list:
    return [fn(*task) for task in tasks]


def _collect(children, pipes, what: str) -> list:
    """Each child's ('ok', value) in child order; the first error (or death) raised."""
    values: list = [None] * len(children)
    waiting = set(range(len(children)))
    while waiting:
        for k in sorted(waiting):
            child, receive = children[k], pipes[k]
            if not receive.poll(0.1 / len(waiting)):
                if not child.is_alive() and not receive.poll(0):
                    child.join()
                    raise BackendError(f"{what} died (exit code {child.exitcode}) without a result")
                continue
            try:
                kind, value = receive.recv()
            except EOFError:
                child.join()
                raise BackendError(f"{what} died (exit code {child.exitcode}) without a result") from None
            if kind == "error":
                raise value
            values[k] = value
            waiting.discard(k)
    return values


def _child_main(send, fn, args) -> None:
    """The forked child: interrupts are the parent's to handle (it kills this process); die with
    the parent (Linux); send ('ok', result) or ('error', exception)."""
    import signal

    global _IN_CHILD
    _IN_CHILD = True
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})  # blocked by the fork
    try:
        import ctypes

        ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass
    try:
        result = ("ok", fn(*args))
    except Exception as exc:
        result = ("error", exc)
    try:
        send.send(result)
    except Exception as exc:  # an exception that does not pickle
        send.send(("error", BackendError(f"{type(result[1]).__name__}: {result[1]} ({exc})")))
