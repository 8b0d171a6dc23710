"""Whether a study can use the scheduler it names and the TLS files it gives, checked before
any executor is built and any chunk is run.

A Dask scheduler runs whatever function a client that reaches it submits, so where a study
runs is a security setting as much as a speed one. Checked here:

- the scheduler string's form (:func:`parse_scheduler`: ``serial``, ``processes``,
  ``local:N``, ``tls://HOST:PORT``, ``tcp://HOST:PORT``), without a connection;
- whether a ``tcp://`` host is this one (:func:`is_loopback`: elsewhere it gets a warning)
  and whether Dask's settings forbid unencrypted connections (:func:`encryption_requirement`);
- the TLS files of a ``tls://`` scheduler (:func:`check_tls_files`): readable, PEM, a key
  that matches its certificate and needs no passphrase (Dask cannot ask for one);
- the scheduler itself (:func:`check_listening`, :func:`check_scheduler`): something listens,
  completes the TLS handshake and answers Dask's handshake in time, or the refusal is named
  (a client certificate of another CA, a TLS scheduler reached over ``tcp://``, an HTTP
  server on the port).

Each refusal is a :class:`SchedulerError` of one line naming its cause, raised before any
chunk, rather than a traceback or a connection that waits without end. The executors
(:mod:`jaxdrift.sweep.executors`, which re-exports the public names) call these checks in
``make_executor``; the spec checks a scheduler string's form with :func:`parse_scheduler`.
"""

from __future__ import annotations

import asyncio
import ipaddress
import os
import socket
import ssl
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple
from urllib.parse import urlsplit

# How long a client waits for a scheduler to connect and answer Dask's handshake: the probe
# before a study (see check_scheduler) and the study's own client.
CONNECT_TIMEOUT_S = 10.0


class SchedulerError(ValueError):
    """A setting of where a study runs (scheduler, TLS files, compilation cache) that cannot
    be used; the message says what is accepted."""


class TLSFiles(NamedTuple):
    """PEM files for a ``tls://`` scheduler: the cluster's CA, and this client's certificate
    (signed by that CA) and key (``None`` when the key is appended to the certificate)."""

    ca_file: str | None = None
    cert: str | None = None
    key: str | None = None

    def security(self):
        """The ``distributed.Security`` of a client of the cluster (encryption required)."""
        from distributed import Security

        return Security(
            tls_ca_file=self.ca_file,
            tls_client_cert=self.cert,
            tls_client_key=self.key,
            require_encryption=True,
        )


def parse_scheduler(text: str | None) -> tuple[str, object]:
    """``(kind, value)`` for a scheduler string, checked for form only (no connection)."""
    if text is None or text in ("", "processes"):
        return "processes", None
    if text == "serial":
        return "serial", None
    if text == "local" or text.startswith("local:"):
        n = text.partition(":")[2] or str(default_worker_count())
        if not n.isdigit() or int(n) < 1:
            raise SchedulerError(f"scheduler = {text!r}: 'local:N' needs an integer N >= 1")
        return "local", int(n)
    kind = text.partition("://")[0]
    if kind in ("tcp", "tls") and text.startswith(f"{kind}://"):
        parts = urlsplit(text)
        try:
            port = parts.port
        except ValueError:
            port = None
        if not parts.hostname or port is None or not 1 <= port <= 65535 or parts.path:
            raise SchedulerError(
                f"scheduler = {text!r}: expected '{kind}://HOST:PORT' (port 1-65535)"
            )
        return kind, (parts.hostname, port)
    raise SchedulerError(
        f"scheduler = {text!r}; allowed: 'serial', 'processes' (default), 'local' or "
        "'local:N' (a Dask LocalCluster of N workers), 'tls://HOST:PORT' (a Dask scheduler "
        "over TLS) or 'tcp://HOST:PORT' (one only trusted hosts can reach)"
    )


def default_worker_count() -> int:
    """The workers ``processes`` and a bare ``local`` get: one per available core
    (``JAXDRIFT_WORKERS`` overrides; a value it cannot use is a :class:`SchedulerError`)."""
    from jaxdrift.sweep.run import default_workers

    try:
        return default_workers()
    except ValueError as err:  # names JAXDRIFT_WORKERS and what it accepts
        raise SchedulerError(str(err)) from None


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback IP addresses (no name is looked up)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_tls_files(tls: TLSFiles | None, address: str) -> TLSFiles:
    """``tls`` if it names readable CA and certificate files (and key, if given) that are
    PEM, with a key that matches the certificate; checked here, before any connection."""
    tls = tls or TLSFiles()
    missing = [
        flag
        for flag, path in (("--tls-ca-file", tls.ca_file), ("--tls-cert", tls.cert))
        if not path
    ]
    if missing:
        raise SchedulerError(
            f"scheduler {address} needs {' and '.join(missing)} (spec keys tls_ca_file, "
            "tls_cert, tls_key): the cluster's CA and a certificate it signed, see README "
            "'On a cluster'"
        )
    for flag, path in (
        ("--tls-ca-file", tls.ca_file),
        ("--tls-cert", tls.cert),
        ("--tls-key", tls.key),
    ):
        if path and not (os.path.isfile(path) and os.access(path, os.R_OK)):
            raise SchedulerError(f"{flag} {path}: no such file, or not readable")
    _check_pem(tls)
    return tls


class _Encrypted(Exception):
    """Raised by the password callback: the key needs a passphrase."""


def _no_passphrase():
    raise _Encrypted


def _check_pem(tls: TLSFiles) -> None:
    """The CA and certificate load as PEM certificates and the key as the certificate's key
    (``ssl`` reads them as Dask will, without asking for a passphrase)."""
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    for flag, path in (("--tls-ca-file", tls.ca_file), ("--tls-cert", tls.cert)):
        try:
            context.load_verify_locations(cafile=path)
        except ssl.SSLError as err:
            raise SchedulerError(
                f"{flag} {path} is not a PEM certificate{_why(err)}; expected a file with "
                "'-----BEGIN CERTIFICATE-----' (README 'On a cluster')"
            ) from None
    key = tls.key or tls.cert
    try:
        context.load_cert_chain(tls.cert, tls.key, password=_no_passphrase)
    except _Encrypted:
        raise SchedulerError(
            f"{'--tls-key' if tls.key else '--tls-cert'} {key}: the key is encrypted and Dask "
            f"cannot ask for its passphrase; use a copy without one (openssl pkey -in {key} "
            "-out NEW.key; chmod 600 NEW.key)"
        ) from None
    except ssl.SSLError as err:
        mismatch = err.reason == "KEY_VALUES_MISMATCH"
        if mismatch and tls.key:
            message = f"--tls-key {tls.key} does not match the certificate {tls.cert}"
        elif mismatch:
            message = f"the key in --tls-cert {tls.cert} does not match its certificate"
        elif tls.key:
            message = f"--tls-key {tls.key} is not a PEM private key{_why(err)}"
        else:
            message = f"--tls-cert {tls.cert} holds no private key; give it with --tls-key"
        raise SchedulerError(message) from None


def _why(err: ssl.SSLError) -> str:
    """OpenSSL's reason, if it gave one: ' (no certificate or crl found)'."""
    return f" ({err.reason.lower().replace('_', ' ')})" if err.reason else ""


def check_listening(
    host: str, port: int, timeout_s: float = 3.0, scheme: str = "tcp", ssl_context=None
) -> None:
    """Raise :class:`SchedulerError` unless something accepts connections there (and, with
    ``ssl_context``, completes a TLS handshake with it)."""
    try:
        sock = socket.create_connection((host, port), timeout=timeout_s)
    except OSError as err:
        raise SchedulerError(
            f"scheduler {scheme}://{host}:{port}: nothing listens there ({err.strerror or err}); "
            "start one with `dask scheduler` and workers with `dask worker` (README "
            "'On a cluster')"
        ) from None
    with sock:
        if ssl_context is None:
            return
        # A full handshake: a wrong CA is named here rather than as a Dask connect timeout,
        # and the scheduler does not log a failed handshake for every study started.
        try:
            with ssl_context.wrap_socket(sock, server_hostname=host):
                return
        except OSError as err:  # ssl.SSLError is one
            raise SchedulerError(
                f"scheduler {scheme}://{host}:{port}: TLS handshake failed "
                f"({getattr(err, 'reason', None) or err}); is it a TLS scheduler, and are "
                "--tls-ca-file, --tls-cert and --tls-key those of its cluster?"
            ) from None


def check_scheduler(
    address: str, tls: TLSFiles | None = None, timeout_s: float | None = None
) -> None:
    """Raise :class:`SchedulerError` unless a Dask scheduler at ``address`` completes Dask's
    handshake with this client within ``timeout_s`` (default :data:`CONNECT_TIMEOUT_S`; with
    ``tls``, this client's certificate): a refusal names its likely cause, and nothing
    waits without end.

    Under TLS 1.3 the server checks the client's certificate after the TLS handshake has
    completed on the client's side, so only an exchange of data shows a refusal; and a
    server that is not Dask's (an HTTP server waits for a request line) may never answer.
    """
    from distributed.comm import connect

    timeout_s = CONNECT_TIMEOUT_S if timeout_s is None else timeout_s
    args = tls.security().get_connection_args("client") if tls else {}

    async def handshake():
        comm = await connect(address, timeout=timeout_s, **args)  # writes and reads a message
        await comm.close()

    try:
        with ThreadPoolExecutor(1) as thread:  # its own event loop, even inside a notebook's
            thread.submit(asyncio.run, asyncio.wait_for(handshake(), timeout_s)).result()
    except TimeoutError:
        raise SchedulerError(
            f"nothing at {address} answers as a Dask scheduler within {timeout_s:g} s (an "
            "HTTP server, such as its dashboard?); give the address `dask scheduler` prints"
        ) from None
    except Exception as err:  # noqa: BLE001  (the connection failed: name why, no traceback)
        from distributed.comm.core import CommClosedError

        # Closed during Dask's handshake, after the TCP connection (and TLS handshake) were
        # made: over TLS, the server's check of this client's certificate; over TCP, a TLS
        # server that cannot read the message.
        closed = isinstance(err, CommClosedError)
        if closed and tls:
            alert = _tls_alert(err)  # what the server said, if it said why (TLS 1.3: it may not)
            why = (
                "signed by another CA?"
                if alert in (None, "TLSV1_ALERT_UNKNOWN_CA")
                else f"it says: {alert.lower().replace('_', ' ')}"
            )
            raise SchedulerError(
                f"the scheduler at {address} does not accept this client's certificate "
                f"{tls.cert} ({why}); use one the cluster's CA signed"
            ) from None
        if closed and _speaks_tls(*parse_scheduler(address)[1]):
            raise SchedulerError(
                f"the scheduler at {address} speaks TLS: use tls://"
                f"{address.removeprefix('tcp://')} with the cluster's certificates "
                "(--tls-ca-file, --tls-cert, --tls-key)"
            ) from None
        raise SchedulerError(
            f"nothing at {address} answers as a Dask scheduler ({type(err).__name__}: "
            f"{err}); give the address `dask scheduler` prints"
        ) from None


def _tls_alert(err: BaseException | None) -> str | None:
    """The reason of the first TLS alert in ``err``'s chain ('TLSV1_ALERT_UNKNOWN_CA')."""
    while err is not None:
        if isinstance(err, ssl.SSLError) and "ALERT" in (err.reason or ""):
            return err.reason
        err = err.__cause__ or err.__context__
    return None


def _speaks_tls(host: str, port: int, timeout_s: float = 3.0) -> bool:
    """True if the server there answers a TLS ClientHello with a TLS record."""
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    context.check_hostname, context.verify_mode = False, ssl.CERT_NONE
    outgoing = ssl.MemoryBIO()
    hello = context.wrap_bio(ssl.MemoryBIO(), outgoing)
    try:
        hello.do_handshake()
    except ssl.SSLWantReadError:  # the ClientHello is written; the answer is read below
        pass
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            sock.sendall(outgoing.read())
            reply = sock.recv(3)
    except OSError:
        return False
    # a handshake (22) or alert (21) record, protocol version 3.x
    return len(reply) == 3 and reply[0] in (21, 22) and reply[1] == 3


def encryption_requirement() -> str | None:
    """What forbids unencrypted connections (the variable or the Dask setting), if set."""
    import dask

    if not dask.config.get("distributed.comm.require-encryption", False):
        return None
    var = "DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION"
    if var in os.environ:
        return f"{var}={os.environ[var]}"
    return "the Dask setting distributed.comm.require-encryption"
