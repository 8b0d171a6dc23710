"""A study over a TLS Dask scheduler: certificates made here, a loopback cluster that requires
them, the serial bits from it, clients without a cluster certificate refused, and nothing
secret in what the study writes. A study that cannot reach the cluster (a key of another
certificate, a CA file that is no PEM, a client certificate of another CA, tcp:// to a TLS
scheduler or to an HTTP server) is refused in one line that names why, before any chunk."""

import datetime
import http.server
import ipaddress
import socket
import ssl
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from jaxdrift import cli
from jaxdrift.sweep import executors, scheduler_checks
from jaxdrift.sweep.executors import (
    WORKER_CONFIG,
    DaskExecutor,
    SchedulerError,
    SerialExecutor,
    TLSFiles,
    check_listening,
    make_executor,
)

SECRET = "jaxdrift-test-secret-7f3a9c"  # an environment variable no result may carry


def make_certificates(folder: Path, name: str) -> TLSFiles:
    """A CA of its own and one certificate it signed for 127.0.0.1 (PEM files in ``folder``)."""
    pytest.importorskip("cryptography")
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.UTC)

    def sign(subject, issuer, public_key, signer, ca: bool):
        builder = (
            x509.CertificateBuilder()
            .subject_name(subject)
            .issuer_name(issuer)
            .public_key(public_key)
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(hours=1))
            .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
        )
        if not ca:
            loopback = x509.IPAddress(ipaddress.ip_address("127.0.0.1"))
            builder = builder.add_extension(x509.SubjectAlternativeName([loopback]), False)
        return builder.sign(signer, hashes.SHA256())

    ca_key, key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{name} CA")])
    ca = sign(ca_name, ca_name, ca_key.public_key(), ca_key, ca=True)
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    cert = sign(subject, ca_name, key.public_key(), ca_key, ca=False)
    files = TLSFiles(*(str(folder / f"{name}-{part}.pem") for part in ("ca", "cert", "key")))
    Path(files.ca_file).write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    Path(files.cert).write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    Path(files.key).write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    Path(files.key).chmod(0o600)
    return files


def cluster_security(files: TLSFiles):
    """What the scheduler and workers of the test cluster use: one certificate for all."""
    from distributed import Security

    return Security(
        tls_ca_file=files.ca_file,
        tls_scheduler_cert=files.cert,
        tls_scheduler_key=files.key,
        tls_worker_cert=files.cert,
        tls_worker_key=files.key,
        tls_client_cert=files.cert,
        tls_client_key=files.key,
        require_encryption=True,
    )


@pytest.fixture(scope="module")
def tls_cluster(tmp_path_factory, xla_cache):
    """A loopback Dask cluster that accepts only TLS clients with a certificate of its CA."""
    distributed = pytest.importorskip("distributed")
    import dask

    from jaxdrift.sweep.worker import worker_env

    root = tmp_path_factory.mktemp("tls")
    certs = root / "certs"
    certs.mkdir(mode=0o700)
    files = make_certificates(certs, "cluster")
    intruder = make_certificates(certs, "intruder")
    # The session's shared cache (conftest.py): a worker loads what others compiled.
    cache = xla_cache
    env = {**worker_env(cache), "JAXDRIFT_TEST_SECRET": SECRET}
    with (
        dask.config.set(WORKER_CONFIG),
        distributed.LocalCluster(
            n_workers=1,
            threads_per_worker=1,
            processes=True,
            protocol="tls",
            host="127.0.0.1",
            dashboard_address=None,
            security=cluster_security(files),
            env=env,
        ) as cluster,
    ):
        assert cluster.scheduler_address.startswith("tls://127.0.0.1:")
        yield {
            "address": cluster.scheduler_address,
            "files": files,
            "intruder": intruder,
            "certs": certs,
            "cache": cache,
            "root": root,
        }


def _spec_file(root: Path) -> Path:
    path = root / "duo.toml"
    path.write_text(
        textwrap.dedent("""
        name = "duo"
        kind = "sweep"
        track = "stadium"
        laps = 3
        chunk_size = 1
        [sweep]
        mu = [0.7, 1.1]
    """)
    )
    return path


def _spec(root: Path, name: str):
    from jaxdrift.sweep.spec import load_spec

    spec = load_spec(_spec_file(root))
    spec.output = root / name
    return spec


def test_a_study_over_tls_gives_the_serial_bits_and_records_no_secret(tls_cluster, monkeypatch):
    from jaxdrift.sweep.study import run_study

    root = tls_cluster["root"]
    monkeypatch.setenv("JAXDRIFT_TEST_SECRET", SECRET)
    executor = make_executor(
        tls_cluster["address"], retries=1, cache_dir=tls_cluster["cache"], tls=tls_cluster["files"]
    )
    assert executor.address.startswith("tls://")
    log: list[str] = []
    spec = _spec(root, "tls")
    out: dict = {}

    def over_tls():
        try:
            out["ds"] = run_study(spec, log=log.append, executor=executor)
        except BaseException as err:  # noqa: BLE001  (re-raised in the test thread)
            out["error"] = err

    # The worker compiles the engine while this process compiles the serial reference: the
    # two compilations are most of the test's time, and there are two cores.
    thread = threading.Thread(target=over_tls, daemon=True)
    thread.start()
    reference = run_study(_spec(root, "serial"), log=lambda m: None, executor=SerialExecutor())
    thread.join(120)
    assert not thread.is_alive(), "the study over TLS did not finish"
    if "error" in out:
        raise out["error"]
    ds = out["ds"]
    assert any("dask: 1 workers at tls://127.0.0.1" in line for line in log), log
    assert set(ds.data_vars) == set(reference.data_vars)
    for name in ds.data_vars:
        assert ds[name].equals(reference[name]), f"{name} differs"
    assert np.array_equal(ds.mu.values, reference.mu.values)

    # What the study wrote names hosts and pids, never the TLS files, their contents, or the
    # environment the client and its workers ran with.
    out = Path(spec.output)
    assert not (out / "failed.json").exists()  # nothing failed
    written = [out / "results.nc", out / "spec.json", *sorted((out / "chunks").glob("*.nc"))]
    pem = [Path(p).read_bytes() for p in tls_cluster["files"]]
    forbidden = [SECRET.encode(), str(tls_cluster["certs"]).encode(), b"-----BEGIN",
                 *(line for text in pem for line in text.splitlines()[1:-1])]  # fmt: skip
    for path in written:
        data = path.read_bytes()
        for needle in forbidden:
            assert needle not in data, f"{path.name} holds {needle[:40]!r}"
    assert socket.gethostname() in ds.attrs["chunk_runs"]  # host names are fine, and there


def test_a_client_without_a_cluster_certificate_is_refused(tls_cluster):
    from distributed import Client
    from distributed.comm.core import CommClosedError

    address = tls_cluster["address"]
    files, intruder = tls_cluster["files"], tls_cluster["intruder"]
    # The CA certificate is no secret; a certificate of another CA must not get in with it.
    stranger = TLSFiles(files.ca_file, intruder.cert, intruder.key).security()
    with pytest.raises(CommClosedError):
        with Client(address, timeout="5s", security=stranger):
            pass
    # Nor a TLS client with no certificate at all (the server asks for one and aborts) ...
    host, port = address.removeprefix("tls://").split(":")
    context = ssl.create_default_context(cafile=files.ca_file)
    context.check_hostname = False
    with socket.create_connection((host, int(port)), timeout=5) as raw:
        # The refusal arrives as an alert or as the connection cut, in the handshake (TLS
        # 1.2) or at the first read (1.3); a server that let us in would wait for a frame
        # and the read would time out instead.
        with pytest.raises((ssl.SSLError, ConnectionResetError)):
            with context.wrap_socket(raw) as tls:
                tls.sendall(b"\0" * 8)
                tls.recv(1)
    # ... nor a plain TCP client.
    with pytest.raises(OSError):
        with Client(address.replace("tls://", "tcp://"), timeout="5s"):
            pass
    # The cluster's own certificate still gets in (so the refusals above were the server's).
    with Client(address, timeout="5s", security=files.security()) as client:
        assert client.submit(sum, [1, 2]).result() == 3


def test_a_scheduler_of_another_ca_is_named_before_the_study_starts(tls_cluster):
    intruder = tls_cluster["intruder"]
    with pytest.raises(SchedulerError, match="TLS handshake failed .*CERTIFICATE_VERIFY_FAILED"):
        make_executor(tls_cluster["address"], tls=intruder)
    with socket.socket() as s:  # a plain TCP listener is no TLS scheduler either
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(SchedulerError, match="TLS handshake failed"):
            check_listening(
                "127.0.0.1",
                port,
                timeout_s=1.0,
                scheme="tls",
                ssl_context=ssl.create_default_context(),
            )


def test_a_tls_scheduler_needs_readable_certificate_files(tmp_path):
    with pytest.raises(SchedulerError, match="needs --tls-ca-file and --tls-cert"):
        make_executor("tls://127.0.0.1:8786")
    ca = tmp_path / "ca.pem"
    ca.write_text("x")
    with pytest.raises(SchedulerError, match="needs --tls-cert"):
        make_executor("tls://127.0.0.1:8786", tls=TLSFiles(str(ca)))
    missing = str(tmp_path / "nope.pem")
    with pytest.raises(SchedulerError, match=f"--tls-cert {missing}: no such file"):
        make_executor("tls://127.0.0.1:8786", tls=TLSFiles(str(ca), missing))


def test_tls_files_with_a_tcp_scheduler_are_refused():
    with pytest.raises(SchedulerError, match="use tls://127.0.0.1:8786"):
        make_executor("tcp://127.0.0.1:8786", tls=TLSFiles("ca.pem", "cert.pem"))


def test_a_tcp_scheduler_off_this_host_prints_one_warning(monkeypatch, capsys):
    reached = []
    monkeypatch.setattr(executors, "check_listening", lambda *a, **k: reached.append(a))
    monkeypatch.setattr(executors, "check_scheduler", lambda *a, **k: None)
    make_executor("tcp://10.1.2.3:8786")
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "warning: scheduler tcp://10.1.2.3:8786 is unauth" in err
    for address in ("tcp://127.0.0.1:8786", "tcp://localhost:8786", "tcp://[::1]:8786"):
        make_executor(address)
    assert capsys.readouterr().err == ""
    assert len(reached) == 4
    assert make_executor("tcp://[::1]:8786").address == "tcp://[::1]:8786"


def test_spec_tls_keys_are_execution_keys_relative_to_the_spec(tmp_path):
    from jaxdrift.sweep.spec import SpecError, parse_spec

    base = {"name": "s", "kind": "sweep", "sweep": {"mu": [0.8]}, "scheduler": "tls://h:8786"}
    spec = parse_spec(
        {**base, "tls_ca_file": "certs/ca.pem", "tls_cert": "/abs/c.pem"}, base_dir=tmp_path
    )
    assert spec.tls_ca_file == str(tmp_path / "certs" / "ca.pem")
    assert spec.tls_cert == "/abs/c.pem" and spec.tls_key is None
    plain = parse_spec(base, base_dir=tmp_path)
    assert spec.to_dict() == plain.to_dict()  # where it runs is not what it computes
    with pytest.raises(SpecError, match="tls_key = 3"):
        parse_spec({**base, "tls_key": 3})


def test_study_command_takes_the_tls_flags():
    from jaxdrift.cli import build_parser

    args = build_parser().parse_args(
        [
            "study",
            "s.toml",
            "--scheduler",
            "tls://h:8786",
            "--tls-ca-file",
            "ca.pem",
            "--tls-cert",
            "c.pem",
            "--tls-key",
            "k.pem",
        ]
    )
    assert (args.tls_ca_file, args.tls_cert, args.tls_key) == ("ca.pem", "c.pem", "k.pem")


# ---- issue 26 item 12: why a study cannot reach the cluster, in one line -----------------


@pytest.fixture
def no_chunk(monkeypatch):
    """A study that gets past the checks fails the test: the refusals come before it."""

    def started(*args, **kwargs):
        raise AssertionError("the study started before the scheduler was checked")

    monkeypatch.setattr("jaxdrift.sweep.study.run_study", started)
    monkeypatch.setenv("JAXDRIFT_XLA_CACHE", "off")
    monkeypatch.delenv("JAXDRIFT_WORKERS", raising=False)


def study_refused(capsys, root: Path, scheduler: str, tls: TLSFiles | None, *expected) -> str:
    """``jaxdrift study`` with these TLS files: exit 2, one stderr line holding each
    ``expected``, and no output folder made."""
    out = root / "refused"
    argv = ["study", str(_spec_file(root)), "--out", str(out), "--scheduler", scheduler]
    for flag, path in zip(("--tls-ca-file", "--tls-cert", "--tls-key"), tls or (), strict=False):
        argv += [flag, path] if path else []
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    for text in expected:
        assert text in err, err
    assert not out.exists()
    return err


def test_a_client_certificate_of_another_ca_is_refused_in_one_line(tls_cluster, capsys, no_chunk):
    address, files, intruder = tls_cluster["address"], tls_cluster["files"], tls_cluster["intruder"]
    stranger = TLSFiles(files.ca_file, intruder.cert, intruder.key)
    host, port = address.removeprefix("tls://").split(":")
    # Under TLS 1.3 the client's side of the handshake completes before the server has
    # checked the client's certificate: a handshake alone does not see the refusal.
    context = stranger.security().get_connection_args("client")["ssl_context"]
    check_listening(host, int(port), scheme="tls", ssl_context=context)
    study_refused(
        capsys,
        tls_cluster["root"],
        address,
        stranger,
        f"the scheduler at {address} does not accept this client's certificate "
        f"{intruder.cert} (signed by another CA?)",
    )


def test_a_key_of_another_certificate_is_named(tls_cluster, capsys, no_chunk, tmp_path):
    from cryptography.hazmat.primitives import serialization

    files, intruder = tls_cluster["files"], tls_cluster["intruder"]
    mismatched = TLSFiles(files.ca_file, files.cert, intruder.key)
    says = f"--tls-key {intruder.key} does not match the certificate {files.cert}"
    study_refused(capsys, tls_cluster["root"], tls_cluster["address"], mismatched, says)
    # The same checks, no cluster needed (nothing listens at port 9): a key that is no PEM,
    # a certificate without its key, one whose appended key is another's, and a key with a
    # passphrase (Dask would ask for it on the terminal).
    nowhere = "tls://127.0.0.1:9"
    both = tmp_path / "both.pem"
    both.write_text(Path(files.cert).read_text() + Path(intruder.key).read_text())
    key = serialization.load_pem_private_key(Path(files.key).read_bytes(), None)
    locked = tmp_path / "locked.key"
    locked.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.BestAvailableEncryption(b"pw"),
        )
    )
    ca, cert = files.ca_file, files.cert
    for key, says in [
        (ca, f"--tls-key {ca} is not a PEM private key"),
        (None, f"--tls-cert {cert} holds no private key; give it with --tls-key"),
        (str(locked), f"--tls-key {locked}: the key is encrypted and Dask cannot ask for"),
    ]:
        with pytest.raises(SchedulerError) as info:
            make_executor(nowhere, tls=TLSFiles(ca, cert, key))
        assert str(info.value).startswith(says), info.value
    with pytest.raises(SchedulerError, match=f"the key in --tls-cert {both} does not match"):
        make_executor(nowhere, tls=TLSFiles(ca, str(both)))


def test_a_ca_file_that_is_not_pem_is_named(tls_cluster, capsys, no_chunk, tmp_path):
    files = tls_cluster["files"]
    garbage = tmp_path / "ca.der"
    garbage.write_bytes(b"\x30\x82\x01\x0a not a PEM file\n")
    study_refused(
        capsys,
        tls_cluster["root"],
        tls_cluster["address"],
        TLSFiles(str(garbage), files.cert, files.key),
        f"--tls-ca-file {garbage} is not a PEM certificate",
    )
    # The key given as the certificate, and a folder given as the CA.
    with pytest.raises(SchedulerError, match=f"--tls-cert {files.key} is not a PEM certificate"):
        make_executor("tls://127.0.0.1:9", tls=TLSFiles(files.ca_file, files.key, files.key))
    with pytest.raises(SchedulerError, match=f"--tls-ca-file {tmp_path}: no such file"):
        make_executor("tls://127.0.0.1:9", tls=TLSFiles(str(tmp_path), files.cert, files.key))


def test_tcp_to_a_tls_scheduler_is_told_to_use_tls(tls_cluster, capsys, no_chunk, monkeypatch):
    import dask

    address = tls_cluster["address"]
    tcp = address.replace("tls://", "tcp://")
    study_refused(
        capsys,
        tls_cluster["root"],
        tcp,
        None,
        f"the scheduler at {tcp} speaks TLS: use {address} with the cluster's certificates",
    )
    # What the README has every node export: Dask reads it when imported (here: already).
    monkeypatch.setenv("DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION", "True")
    with dask.config.set({"distributed.comm.require-encryption": True}):
        study_refused(
            capsys,
            tls_cluster["root"],
            "tcp://127.0.0.1:9",
            None,
            "DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION=True refuses "
            "tcp://127.0.0.1:9, which is unencrypted; use tls://127.0.0.1:9",
        )


def test_an_http_server_on_the_port_is_refused_in_time(tls_cluster, capsys, no_chunk, monkeypatch):
    class Quiet(http.server.BaseHTTPRequestHandler):
        def log_message(self, *args):
            pass

    # An HTTP server reads a request line, a Dask client waits for the handshake's reply:
    # without a deadline on the whole exchange, each waits for the other forever.
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    # the probe (check_scheduler) reads its timeout where it is defined
    monkeypatch.setattr(scheduler_checks, "CONNECT_TIMEOUT_S", 1.0)
    address = f"tcp://127.0.0.1:{server.server_address[1]}"
    t0 = time.perf_counter()
    try:
        study_refused(
            capsys,
            tls_cluster["root"],
            address,
            None,
            f"nothing at {address} answers as a Dask scheduler within 1 s (an HTTP server",
        )
    finally:
        server.shutdown()
        server.server_close()
    assert time.perf_counter() - t0 < 5


def test_a_refused_client_is_one_line_from_the_executor(tls_cluster, capsys, monkeypatch, tmp_path):
    address, files, intruder = tls_cluster["address"], tls_cluster["files"], tls_cluster["intruder"]
    stranger = TLSFiles(files.ca_file, intruder.cert, intruder.key)
    executor = DaskExecutor(address, None, security=stranger.security())
    with pytest.raises(SchedulerError, match=f"the scheduler at {address} refused this client"):
        executor.map(sum, [[1, 2]], on_done=None, on_failed=None, log=lambda m: None)
    # Past the checks (here: skipped), the study's own client is refused in one line too.
    monkeypatch.setattr(executors, "check_scheduler", lambda *a, **k: None)
    monkeypatch.setenv("JAXDRIFT_XLA_CACHE", "off")
    monkeypatch.delenv("JAXDRIFT_WORKERS", raising=False)
    argv = ["study", str(_spec_file(tmp_path)), "--out", str(tmp_path / "out"), "--scheduler",
            address, "--tls-ca-file", files.ca_file, "--tls-cert", intruder.cert,
            "--tls-key", intruder.key]  # fmt: skip
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert "Traceback" not in err, err
    assert last.startswith(f"jaxdrift study: the scheduler at {address} refused this client"), err
