"""Connecting to Dask: a running scheduler (tcp:// or tls://, with certificate files) or a
locked-down local cluster, and the hosts' task slots.  [edge: dask.distributed, the optional
extra `aobake[distributed]`]

dask itself is imported inside the functions that need it, so a missing install is a
BackendUnavailable naming the extra. aobake.distributed runs batch assets and tiled bakes on
the client given here.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
from collections import Counter

from .errors import BackendUnavailable, ConfigError
from .paths import check_regular

INSTALL_HINT = "pip install 'aobake[distributed]' (make install does)"
# Dask's nannies set MALLOC_TRIM_THRESHOLD_ in their workers, which turns off glibc's dynamic mmap
# threshold: every large numpy temporary becomes a fresh mmap. Measured: traces 10-25 % slower
# in a worker than in the client. None unsets it (distributed.nanny._get_env_variables).
NANNY_TRIM = "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"



def parse_cluster(spec: str) -> int:
    """Worker count of a `local:N` cluster spec (N >= 1); anything else raises ConfigError."""
    kind, _, count = str(spec).partition(":")
    if kind != "local" or not count.isdigit() or int(count) < 1:
        raise ConfigError(f"--cluster {spec!r}: expected local:N, N worker processes (for example local:4)")
    return int(count)


def dask_distributed():
    """The dask.distributed module, or BackendUnavailable with the install hint."""
    try:
        import distributed
    except ImportError as exc:
        raise BackendUnavailable(f"dask.distributed is not installed ({exc}); {INSTALL_HINT}") from None
    return distributed


CONNECT_TIMEOUT_S = 20  # a bad or unreachable address fails after this, never hangs ($AOBAKE_CONNECT_TIMEOUT)


def connect_timeout() -> float:
    """Seconds a connection to a scheduler may take: $AOBAKE_CONNECT_TIMEOUT, else CONNECT_TIMEOUT_S."""
    try:
        value = float(os.environ.get("AOBAKE_CONNECT_TIMEOUT", CONNECT_TIMEOUT_S))
    except ValueError:
        raise ConfigError(f"AOBAKE_CONNECT_TIMEOUT={os.environ['AOBAKE_CONNECT_TIMEOUT']!r}: not a number of "
                          "seconds") from None
    if not 0 < value <= 3600:
        raise ConfigError(f"AOBAKE_CONNECT_TIMEOUT={value:g}: seconds in (0, 3600]")
    return value
SCHEMES = ("tcp", "tls")  # what --scheduler takes (tcp: trusted networks only; docs: the scale-out guide)


def check_address(address) -> str:
    """A scheduler address as Dask takes it: tcp://HOST:PORT or tls://HOST:PORT (a bare HOST:PORT
    is tcp); anything else raises ConfigError before any connection is tried."""
    text = str(address).strip() if address is not None else ""
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text
    host, colon, port = rest.rpartition(":")
    if (scheme not in SCHEMES or not colon or not host.strip("[]") or not port.isdigit()
            or not 0 < int(port) < 65536 or "/" in rest or any(c.isspace() or c == "\x00" for c in rest)):
        raise ConfigError(f"--scheduler {text!r}: expected tcp://HOST:PORT or tls://HOST:PORT "
                          "(for example tls://head:8786)")
    return f"{scheme}://{rest}"


@dataclasses.dataclass(frozen=True)
class TlsFiles:
    """Certificate files for a tls:// scheduler (--tls-ca, --tls-cert, --tls-key). Unset ones come
    from the Dask config (distributed.comm.tls.*), as `dask worker` reads them."""

    ca: str | None = None
    cert: str | None = None
    key: str | None = None

    def security(self, dd, address: str = "tls://"):
        """A distributed.Security requiring encryption with these files (and the config's)."""
        for what, path in (("--tls-ca", self.ca), ("--tls-cert", self.cert), ("--tls-key", self.key)):
            if path is not None:
                check_regular(path, f" ({what})", ConfigError)
        given = {k: v for k, v in (("tls_ca_file", self.ca), ("tls_client_cert", self.cert),
                                   ("tls_client_key", self.key)) if v is not None}
        security = dd.Security(require_encryption=True, **given)
        if not (security.tls_client_cert and security.tls_ca_file):
            # else Dask's TLS connector fails with "TypeError: TLS expects a ssl_context"
            raise ConfigError(f"--scheduler {address}: TLS needs --tls-ca and --tls-cert (and --tls-key unless "
                              "the certificate file holds it), or distributed.comm.tls.* in the Dask config")
        return security

    @property
    def given(self) -> bool:
        return any((self.ca, self.cert, self.key))


@contextlib.contextmanager
def connect(scheduler: str | None = None, cluster: str | None = None, tls: TlsFiles | None = None):
    """Yield a dask Client: of the running scheduler at `scheduler` (tcp:// or tls://host:8786), or
    of a LocalCluster started for `cluster` ('local:N': N worker processes) and closed afterwards.

    The local cluster is locked down: TLS on 127.0.0.1 with a temporary certificate that only this
    process and its workers hold (Security.temporary(): a process that connects to one of its
    ports gets no further than the handshake), no dashboard and no HTTP endpoints.

    Local workers get one Dask thread each: a tile's trace threads itself (trace_tile gives each
    task its share of the host's cores), and separate processes sidestep the GIL held between
    Embree calls.
    """
    if (scheduler is None) == (cluster is None):
        raise ConfigError("give a scheduler address or a local:N cluster, one of them")
    n = parse_cluster(cluster) if cluster is not None else 0
    tls = tls or TlsFiles()
    if scheduler is not None:
        address = check_address(scheduler)
        if tls.given and not address.startswith("tls://"):
            raise ConfigError(f"--scheduler {scheduler}: --tls-ca/--tls-cert/--tls-key need a tls:// address")
    dd = dask_distributed()
    if scheduler is not None:
        try:
            security = tls.security(dd, address) if address.startswith("tls://") else None
            timeout = connect_timeout()
            client = dd.Client(address, timeout=f"{timeout}s", security=security)
        except ConfigError:
            raise
        except Exception as exc:  # OSError, TimeoutError, ValueError (a bad certificate), ssl.SSLError ...
            raise BackendUnavailable(f"--scheduler {scheduler}: cannot connect within {connect_timeout():g} s "
                                     f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None
        with client:
            yield client
        return
    import dask

    try:
        security = dd.Security.temporary()
    except ImportError as exc:  # Security.temporary needs the cryptography package
        raise BackendUnavailable(f"--cluster needs the cryptography package for its TLS certificate ({exc}); "
                                 f"{INSTALL_HINT}") from None
    # silence the workers' logs: their failures reach the client as task errors, and a loaded
    # machine makes them log heartbeat errors while the cluster shuts down
    config: dict = {NANNY_TRIM: None, "distributed.scheduler.http.routes": [], "distributed.worker.http.routes": []}
    # a nanny started earlier in this process (another cluster's) leaves MALLOC_TRIM_THRESHOLD_ in
    # os.environ, which every worker spawned later inherits whatever the config says
    trim = os.environ.pop("MALLOC_TRIM_THRESHOLD_", None)
    with _restored_env("MALLOC_TRIM_THRESHOLD_", trim), dask.config.set(config), dd.LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, protocol="tls://", host="127.0.0.1",
            # the scheduler's HTTP server listens before stop_http can close it: on a free
            # loopback port, not on 8787 (where it answered /sitemap.json, and a taken 8787 made
            # Dask print a 4-line UserWarning)
            security=security, dashboard_address=None, worker_dashboard_address=None,
            scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
            silence_logs=logging.CRITICAL) as local:
        stop_http(local.scheduler)
        with dd.Client(local, security=security) as client:
            client.run(_stop_worker_http)
            yield client


@contextlib.contextmanager
def _restored_env(name: str, value: str | None):
    """Put os.environ[name] back to `value` (None: leave it unset) on the way out."""
    try:
        yield
    finally:
        if value is not None:
            os.environ[name] = value


def stop_http(server) -> None:
    """Close a Dask server's HTTP listener (the scheduler's starts on :8787 even without a
    dashboard; its routes are emptied by the config, and nothing should listen at all)."""
    http = getattr(server, "http_server", None)
    if http is not None:
        http.stop()


def _stop_worker_http(dask_worker=None) -> None:
    """On each local worker: close its HTTP listener (metrics and health routes, plain HTTP)."""
    stop_http(dask_worker)


def host_slots(client) -> dict[str, int]:
    """Dask threads per worker host: the tasks that may trace at the same time on that machine."""
    slots: Counter[str] = Counter()
    for w in client.scheduler_info(n_workers=-1)["workers"].values():
        slots[w["host"]] += int(w["nthreads"])
    return dict(slots)
