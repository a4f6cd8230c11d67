"""Checks of what a search will use, each answering within seconds with one line: the output directory,
the MLflow tracking URI, the Ray address (before Ray starts: Ray itself retries an unreachable address for
about 13 minutes), and the GPUs the trials ask for (once Ray is up: Tune would wait for them forever).

`ray_environment` runs before `import ray` (Ray reads these settings when it is imported): a local Ray
binds loopback only.
"""

from __future__ import annotations

import contextlib
import glob
import ipaddress
import json
import os
import shutil
import socket
import sys
import tempfile
import urllib.error
import urllib.request
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlparse

from mil_tune.errors import ConfigError

if TYPE_CHECKING:
    from mil_tune.config import Experiment


def default_tracking_uri(output: Path) -> str:
    """A search's or campaign's own store: a SQLite file beside it (MLflow 3's file store is in maintenance
    mode; a SQLite file serves the UI)."""
    return f"sqlite:///{Path(output).resolve() / 'mlflow.db'}"


def sqlite_file(uri: str) -> Path | None:
    """The database file of a `sqlite:///<file>` tracking URI; None for any other URI."""
    return Path(uri.removeprefix("sqlite:///")) if uri.startswith("sqlite:///") else None

def is_plain_name(name: object) -> bool:
    """A file name inside its folder, as a file someone else wrote may give one: no separator, and not '',
    '.' or '..' (which would name the folder itself or the one above it)."""
    return isinstance(name, str) and name not in ("", ".", "..") and "/" not in name and "\\" not in name


def store_template(templates: Path) -> Path:
    """The empty MLflow store of this MLflow version, kept under `templates` (the data cache), that every new
    SQLite store starts as a copy of (`tracking.seed_sqlite_store`)."""
    from importlib.metadata import version

    return templates / f"mlflow-{version('mlflow')}-empty.db"


SQLITE_PATH_MAX = 480  # SQLite opens no file whose path reaches 512 bytes; less its journal's and copies' suffixes


def check_sqlite_path(db: Path, what: str) -> None:
    """A SQLite store's path that SQLite can open and a `sqlite:///` URI keeps whole: a longer one made MLflow
    retry for 100 s and fail with a traceback; '?' began the URI's query and '%' an escape, so the store went
    to another file than the one named."""
    text = str(db.resolve())
    if "?" in text or "%" in text:
        raise ConfigError(f"{what}: the path of its MLflow store {text} has a '?' or '%', which a sqlite:/// URI "
                          "reads as a query or an escape: choose a path without them")
    if len(os.fsencode(text)) > SQLITE_PATH_MAX:
        raise ConfigError(f"{what}: the path of its MLflow store is {len(os.fsencode(text))} bytes; SQLite opens "
                          f"paths of up to {SQLITE_PATH_MAX} here: choose a shorter one")


SQLITE_HEADER = b"SQLite format 3\x00"  # the first 16 bytes of every SQLite database file


def check_sqlite_store(uri: str, where: str, must_exist: bool = True) -> None:
    """A SQLite store that a command reads must be there (`must_exist`), and be a database: opening a
    missing one would create it (and its folder), and a damaged one is an 80-line SQLAlchemy traceback."""
    db = sqlite_file(uri)
    if db is None or (not must_exist and not db.exists()):
        return
    if db.is_dir():
        raise ConfigError(f"{where}: its MLflow store {db} is a folder, not a database file")
    if not db.is_file():
        raise ConfigError(f"{where}: its MLflow store {db} does not exist")
    with open(db, "rb") as f:
        if f.read(len(SQLITE_HEADER)) != SQLITE_HEADER:
            raise ConfigError(f"{where}: its MLflow store {db} is not a SQLite database (damaged?)")
    problem = _sqlite_damage(db)
    if problem is not None:
        raise ConfigError(f"{where}: its MLflow store {db} is damaged ({problem}); restore it from a copy, or "
                          "start a new --output")


def _sqlite_damage(db: Path) -> str | None:
    """SQLite's own quick check of a database file, read-only: what is wrong (a truncated copy, a torn write),
    or None. A truncated file keeps its header, and MLflow would fail on it with a 90-line traceback."""
    import sqlite3

    try:
        with contextlib.closing(sqlite3.connect(f"{db.resolve().as_uri()}?mode=ro", uri=True, timeout=5)) as con:
            verdict = con.execute("PRAGMA quick_check(1)").fetchone()[0]
    except sqlite3.OperationalError as e:
        return None if "locked" in str(e) else str(e)  # a search writing to it now is no damage
    except sqlite3.DatabaseError as e:
        return str(e)
    return None if verdict == "ok" else str(verdict)


def _check_writable_now(db: Path) -> None:
    """A store another process holds in a long transaction: MLflow would wait 30 s on it and end in a 99-line
    traceback. A write lock taken and given back at once (other searches' writes last milliseconds)."""
    import sqlite3

    try:
        with contextlib.closing(sqlite3.connect(db, timeout=LOCK_WAIT_S, isolation_level=None)) as con:
            con.execute("BEGIN IMMEDIATE")
            con.execute("ROLLBACK")
    except sqlite3.OperationalError as e:
        if "locked" in str(e):  # a read-only copy (ui on a mounted run) is no one's lock: left to the reader
            raise ConfigError(f"tracking.uri: the MLflow store {db} is locked by another process (a write held "
                              f"over {LOCK_WAIT_S:g} s); let it finish, or log to another store") from None


LOCK_WAIT_S = 5.0
CONNECT_TIMEOUT_S = 5.0
REMOTE_TIMEOUT_S = 15.0  # a bucket's region lookup and first listing
# Ray's own connection settings, read when ray is imported: a reachable port that is not a Ray head then
# fails in seconds, not after 20 attempts of ~40 s.
RAY_CONNECT_ENV = {"RAY_py_gcs_connect_timeout_s": "5", "RAY_gcs_rpc_server_connect_timeout_s": "2",
                   "RAY_NUM_REDIS_GET_RETRIES": "2", "RAY_CLIENT_INITIAL_CONNECTION_TIMEOUT_S": "2",
                   "RAY_CLIENT_MAX_CONNECTION_TIMEOUT_S": "4"}


NAME_MAX = 255  # bytes in one file name (Linux, macOS): every call on a longer one is an OSError


def overlong_name(path: str | Path) -> str | None:
    """The first name in `path` longer than the file system takes, cut for a message; None if all fit."""
    for name in Path(path).parts:
        if len(os.fsencode(name)) > NAME_MAX:
            return f"{name[:24]}...{name[-8:]} ({len(os.fsencode(name))} bytes)"
    return None


def overlong_problem(path: str | Path) -> str | None:
    """What is wrong with `path`'s length, as a message's clause; None if every name fits."""
    name = overlong_name(path)
    return None if name is None else f"the name {name} is longer than the {NAME_MAX} bytes a file name may have"


def resolved_path(path: str | Path, what: str) -> Path:
    """`path` made absolute with its links followed; a symlink loop is one line naming `what`."""
    try:
        return Path(path).resolve()
    except RuntimeError:  # pathlib's "Symlink loop from ..."
        raise ConfigError(f"{what}: {path} is a symlink loop") from None


def file_problem(path: str | Path) -> str | None:
    """Why `path` cannot be read as a data file, as a message's clause; None for a regular file (or a link to
    one). A FIFO, socket or device passes `exists()` but would block the read or never end it."""
    p = Path(path)
    if p.is_file():
        return None
    if p.is_dir():
        return "is a folder, not a file"
    return "is not a regular file (a FIFO, socket or device)" if p.exists() else "is missing"


def check_path_fits(path: str | Path, what: str) -> None:
    if (problem := overlong_problem(path)) is not None:
        raise ConfigError(f"{what}: {problem}")


def check_output(path: Path, what: str = "--output") -> None:
    """The directory `what` names can be created (or is a directory) and written."""
    check_path_fits(path, what)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{what} {path} is a file, not a directory")
    ancestor = path
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ConfigError(f"{what} {path}: {ancestor} is a file, so the directory cannot be created")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ConfigError(f"{what} {path}: {ancestor} is not writable")
    try:  # root passes os.access everywhere, and /proc or a read-only mount refuse only a real write
        with tempfile.TemporaryFile(dir=ancestor):  # unnamed: nothing is left behind
            pass
    except OSError as e:
        raise ConfigError(f"{what} {path}: {ancestor} is not writable ({e.strerror})") from None
    low = disk_nearly_full(ancestor)
    if low is not None:
        raise ConfigError(f"{what} {path}: {low}; free space there, or choose another folder")


LOW_DISK_BYTES = 1 << 20  # under this, the next checkpoint or trial record would not fit


def disk_nearly_full(path: Path) -> str | None:
    """"the disk holding PATH has N KiB free" where that is under LOW_DISK_BYTES; None where there is room
    (or the disk cannot be asked)."""
    try:
        free = shutil.disk_usage(path).free
    except OSError:
        return None
    return f"the disk holding {path} has {free // 1024} KiB free" if free < LOW_DISK_BYTES else None


def check_folder(path: str | None, what: str) -> None:
    """A folder setting (`store.path`, `resources.storage`): a local folder that can be written, or a URI
    (s3://, gs://) whose filesystem answers within seconds (credentials, bucket, network)."""
    if path is None:
        return
    if "://" not in path or path.startswith("file://"):
        check_output(Path(path.removeprefix("file://")).expanduser(), what)
        return
    _check_remote_folder(path, what)


def _check_remote_folder(uri: str, what: str) -> None:
    """The URI's filesystem, reached through pyarrow (as Tune and the store reach it), in a thread: a call
    that would wait on the network longer than `REMOTE_TIMEOUT_S` is abandoned and said."""
    import threading

    from pyarrow import fs as pafs

    failure: list[str] = []

    def probe() -> None:
        try:
            filesystem, where = pafs.FileSystem.from_uri(uri)
            filesystem.get_file_info(where)
        except (OSError, ValueError) as e:  # pyarrow's errors: no credentials, no bucket, an unknown scheme
            failure.append(" ".join(str(e).split())[:200])

    thread = threading.Thread(target=probe, daemon=True)
    thread.start()
    thread.join(REMOTE_TIMEOUT_S)
    if thread.is_alive():
        raise ConfigError(f"{what} {uri}: its filesystem did not answer within {REMOTE_TIMEOUT_S:.0f} s")
    if failure:
        raise ConfigError(f"{what} {uri}: {failure[0]}")


MLFLOW_PROBE = "api/2.0/mlflow/experiments/search?max_results=1"  # a read every MLflow server answers


def _http_get(uri: str, path: str) -> bytes:
    try:
        with urllib.request.urlopen(f"{uri.rstrip('/')}/{path}", timeout=CONNECT_TIMEOUT_S) as r:
            return bytes(r.read(1 << 16))
    except urllib.error.HTTPError as e:
        if e.code in (401, 403):  # a server behind authentication: MLflow's client brings the credentials
            return b"{}"
        raise ConfigError(f"tracking.uri {uri}: the server answered /{path.split('?')[0]} with HTTP {e.code}; "
                          "is it an MLflow tracking server?") from None
    except (urllib.error.URLError, OSError) as e:
        reason = getattr(e, "reason", e)
        raise ConfigError(f"tracking.uri {uri}: no MLflow server answers ({reason})") from None


def _http_health(uri: str) -> None:
    """The server is up (/health) and speaks MLflow's REST API (another web server also answers /health)."""
    _http_get(uri, "health")
    try:
        answer = json.loads(_http_get(uri, MLFLOW_PROBE))
    except ValueError:
        answer = None
    if not isinstance(answer, dict):
        raise ConfigError(f"tracking.uri {uri}: the server does not answer MLflow's REST API; is it an MLflow "
                          "tracking server?")


def _parsed_url(uri: str) -> str:
    """The URI's scheme, once its host and port parse (a port 'abc' or an unclosed '[' is one line)."""
    try:
        parsed = urlparse(uri)
        _ = parsed.port  # urllib parses the port only when asked
    except ValueError as e:
        raise ConfigError(f"tracking.uri {uri!r}: not a URL ({e})") from None
    if parsed.scheme in ("http", "https") and not parsed.hostname:
        raise ConfigError(f"tracking.uri {uri!r}: names no host")
    return parsed.scheme


def check_tracking(uri: str | None) -> None:
    """An MLflow tracking URI that is a SQLite file in a folder that exists and can be written, or a server
    that answers."""
    if uri is None:
        return
    scheme = _parsed_url(uri)
    if scheme in ("http", "https"):
        try:
            _http_health(uri)
        except (ValueError, UnicodeError) as e:  # a host urllib cannot encode or reach by name
            raise ConfigError(f"tracking.uri {uri!r}: {e}") from None
        return
    if scheme == "sqlite":
        db = sqlite_file(uri)
        check_path_fits(db or uri, "tracking.uri")
        if db is None or not db.name or db.name == ":memory:":  # an in-memory store vanishes with the process
            raise ConfigError(f"tracking.uri {uri!r}: name a database file, sqlite:///<path>.db")
        check_sqlite_path(db, "tracking.uri")
        if not db.parent.is_dir():  # MLflow would create it, so a typo makes folders
            raise ConfigError(f"tracking.uri {uri}: the folder {db.parent} does not exist")
        check_output(db.parent, "tracking.uri's folder")  # MLflow writes its database there
        if db.exists() and (not db.is_file() or db.stat().st_size):  # an empty file MLflow fills as a new store
            check_sqlite_store(uri, "tracking.uri")
            _check_writable_now(db)
        return
    if scheme in ("databricks", "databricks-uc"):
        return
    raise ConfigError(f"tracking.uri {uri!r}: use sqlite:///<file>.db or http(s)://<mlflow server> (an MLflow "
                      "server for a shared store)")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _host_port(address: str) -> tuple[str, int]:
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ConfigError(f"resources.address {address!r} is not HOST:PORT (or ray://HOST:PORT)")
    if not 0 < int(port) < 65536:
        raise ConfigError(f"resources.address {address!r}: port {port} is not 1-65535")
    if any(len(label) > 63 for label in host.split(".")) or len(host) > 253:
        raise ConfigError(f"resources.address {address!r}: {host[:40]}... is not a host name (too long)")
    return host.strip("[]"), int(port)


def check_address(address: str | None) -> None:
    """A Ray address that answers within seconds, and answers gRPC (the protocol of Ray's GCS and of Ray
    Client); what then answers is Ray's to say, in seconds too: `ray_environment` shortens its retries."""
    if not address:  # a local Ray ("local" and "" read as None in the config)
        return
    if address == "auto":
        raise ConfigError("resources.address 'auto': give the head's HOST:PORT (or ray://HOST:10001)")
    host, port = _host_port(address)
    if address.startswith("ray://"):
        try:
            import grpc  # noqa: F401  (Ray Client needs ray[client])
        except ImportError:
            raise ConfigError(f"resources.address {address}: Ray Client needs pip install 'ray[client]'") from None
    try:
        with socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S) as conn:
            speaks_grpc = _answers_http2(conn)
    except socket.gaierror:
        raise ConfigError(f"resources.address {address}: cannot resolve {host}") from None
    except TimeoutError:
        raise ConfigError(f"resources.address {address}: no answer within {CONNECT_TIMEOUT_S:.0f} s") from None
    except OSError as e:
        raise ConfigError(f"resources.address {address}: {e.strerror or e}; is a Ray head running there?") from None
    if not speaks_grpc and os.environ.get("RAY_USE_TLS", "0") in ("", "0"):  # under TLS the probe cannot tell
        raise ConfigError(f"resources.address {address}: something answers there, but not gRPC, so not a Ray "
                          "head (the GCS port is 6379 by default; Ray Client's is ray://HOST:10001)")


# HTTP/2's client preface and an empty SETTINGS frame: a gRPC server (Ray's GCS, Ray Client) answers with a
# SETTINGS frame of its own; an HTTP/1 server, a database or a closed socket does not. Ray's own client would
# take 10-30 s to give up on such a port.
HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def _answers_http2(conn: socket.socket) -> bool:
    """Whether the peer answers HTTP/2's preface with a SETTINGS frame (a 9-byte header of type 4)."""
    conn.sendall(HTTP2_PREFACE)
    header = b""
    while len(header) < 9:
        chunk = conn.recv(9 - len(header))
        if not chunk:
            return False
        header += chunk
    return header[3] == 4


def ray_environment(address: str | None) -> None:
    """Settings Ray reads at import. A local Ray (or a head on this host's loopback) keeps its node address
    on 127.0.0.1, so every listener (GCS, raylet, object manager, workers, agents) binds loopback only.
    `ray.init(_node_ip_address="127.0.0.1")` does not: Ray rewrites 127.0.0.1 to the host's address and
    binds all interfaces. A remote cluster is the user's explicit choice and is left as Ray configures it."""
    host = _host_port(address)[0] if address else None
    if host is None or is_loopback(host):
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    if host is not None:  # joining a cluster: fail in seconds where Ray would retry for minutes
        for key, value in RAY_CONNECT_ENV.items():
            os.environ.setdefault(key, value)


def check_local_gpus(address: str | None, wanted: float | None) -> None:
    """Before anything starts: a local Ray sees this machine's CUDA devices, and no more."""
    if address or not wanted:
        return
    if sys.platform == "linux" and not glob.glob("/dev/nvidia[0-9]*") and not os.path.exists("/dev/kfd"):
        check_gpus(wanted, {"GPU": 0.0})  # no GPU device at all: said without importing torch (seconds)
    import torch

    check_gpus(wanted, {"GPU": float(torch.cuda.device_count())})


def preflight(exp: Experiment, output: Path, cache: Path | None = None) -> None:
    """Every check of the machine and the services a search in `output` (its datasets in `cache`) needs,
    each one line: run before the modules that start Ray and MLflow are imported (seconds), and again as
    the search opens."""
    check_output(output)
    if cache is not None:
        check_output(cache, "--cache")
        if output.resolve().is_relative_to(cache.resolve()):  # a cleaned cache would take the results with it
            raise ConfigError(f"--output {output} lies in the data cache {cache}: give a folder outside it")
    check_tracking(exp.tracking.uri)
    if exp.tracking.uri is None:
        check_sqlite_path(output / "mlflow.db", "--output")
    check_written_in_place(output, exp.tracking.uri is None)
    if cache is not None:
        template = store_template(cache)
        check_sqlite_path(template, "--cache")
        if template.is_dir():
            raise ConfigError(f"--cache {cache}: {template} is a folder where mil_tune keeps its empty MLflow "
                              "store; remove it")
    check_address(exp.resources.address)
    check_local_cpus(exp.resources.address, exp.resources.cpus_per_trial)
    check_local_gpus(exp.resources.address, exp.resources.gpus_per_trial)
    _check_store(exp, cache)
    check_folder(exp.resources.storage, "resources.storage")


def check_written_in_place(folder: Path, own_store: bool) -> None:
    """The files of a search's `folder` that it writes into rather than replaces (the trial records it
    appends to, and its SQLite store where it has its own) can be opened for writing: a read-only
    trials.jsonl failed each trial's record in Tune's callback, 99 lines of tracebacks and exit 1, the run
    left marked running."""
    from mil_tune.pipeline.rundir import TRIALS_FILE  # here: rundir imports this module

    for name in (TRIALS_FILE, *(("mlflow.db",) if own_store else ())):
        path = folder / name
        if not path.is_file():
            continue
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_APPEND))  # opened, nothing written
        except OSError as e:
            raise ConfigError(f"--output {folder}: {path} cannot be written ({e.strerror}); make it writable "
                              "(chmod u+w)") from None


def _check_store(exp: Experiment, cache: Path | None) -> None:
    """The training store can be written, its test results' folder too: where it could not, every trial's
    policy was thrown away after its training, and the final test failed with a traceback."""
    if not exp.store.enabled:
        return
    if exp.store.path is not None:
        check_folder(exp.store.path, "store.path")
    elif exp.resources.storage is None and cache is not None:  # the default: `policies` in the data cache
        from mil_tune.store import TEST_RESULTS

        for folder in (cache / "policies", cache / "policies" / TEST_RESULTS):
            check_output(folder, "the training store (store.path's default)")


def check_local_cpus(address: str | None, wanted: float) -> None:
    """Before anything starts: a trial that asks for more CPUs than this machine has would wait for ever."""
    if not address:
        check_cpus(wanted, {"CPU": float(os.cpu_count() or 1)})


def check_cpus(wanted: float, cluster: dict[str, float]) -> None:
    _check_fits("CPU", "cpus_per_trial", wanted, cluster, "a node that large")


def check_gpus(wanted: float, cluster: dict[str, float]) -> None:
    _check_fits("GPU", "gpus_per_trial", wanted, cluster, "a GPU node")


def _check_fits(kind: str, field: str, wanted: float, cluster: dict[str, float], node: str) -> None:
    """A trial asking for more of `kind` than Ray sees would wait for ever: one line instead."""
    have = float(cluster.get(kind, 0.0))
    if wanted > 0 and wanted > have + 1e-9:
        raise ConfigError(f"resources.{field} {wanted:g}: Ray sees {have:g} {kind}s, so no trial could start "
                          f"(on an autoscaling cluster, start {node} first)")


__all__ = ["NAME_MAX", "RAY_CONNECT_ENV", "check_address", "check_cpus", "check_folder", "check_gpus",
           "check_local_cpus", "check_local_gpus", "check_output", "check_path_fits", "check_sqlite_path",
           "check_sqlite_store", "check_tracking", "default_tracking_uri", "is_loopback", "is_plain_name",
           "overlong_name", "overlong_problem", "preflight", "ray_environment", "sqlite_file", "store_template"]
