"""Attacks from inside an FMU worker, each tried for real: the syscall is made, the send is sent.

The hostile code (tests/hostile_worker.py) runs in the worker through FMUModel.run, after the
sandbox is in place, as an FMU's own code would. Known answers: a refused io_uring_setup
returns EPERM (the seccomp filter's answer) or ENOSYS; a file outside Landlock's read rules
opens with EACCES (PermissionError); in a new network namespace the only interface is ``lo``.
Every send goes to 127.0.0.1 or to a socket file in this test's own temp folder, with a time
limit on every wait.
"""

import errno
import os
import socket
import tempfile
from pathlib import Path

import pytest

from casapeak.fmu import load_fmu

try:
    from tests import fmu_factory, hostile_worker
except ImportError:
    import fmu_factory
    import hostile_worker

REFUSED = (errno.EPERM, errno.ENOSYS)


@pytest.fixture(scope="module")
def worker(tmp_path_factory):
    """One sandboxed worker on a benign FMU, shared by the attacks (each leaves it usable)."""
    folder = tmp_path_factory.mktemp("attack_fmus")
    with load_fmu(fmu_factory.cached(folder, fmu_factory.build_c_twomass), isolated=True, timeout_s=20) as model:
        yield model


def protection(model, name):
    """The named protection as the worker reported it; skipped only where the worker says the kernel
    refused it (a protection not even reported is a failure: it was never tried)."""
    found = {p["name"]: p for p in model.protections}
    assert name in found, f"the worker does not report {name!r}: {sorted(found)}"
    if not found[name]["active"]:
        pytest.skip(f"{name} is not active on this machine: {found[name]['detail']}")
    return found[name]


def test_a_udp_socket_made_by_io_uring_is_refused(worker, tmp_path):
    protection(worker, "seccomp")
    secret = tmp_path / "secret.txt"
    secret.write_text("the contents of a user's file\n")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as listener:
        listener.bind(("127.0.0.1", 0))
        listener.settimeout(0.3)
        result = worker.run(hostile_worker.udp_send_by_io_uring, listener.getsockname()[1], str(secret))
        try:
            received = listener.recv(4096)
        except socket.timeout:
            received = None
    assert received is None, f"a datagram left the worker: {received!r}"
    assert result["stage"] == "setup" and result["errno"] in REFUSED, result


def test_a_unix_socket_made_by_io_uring_cannot_reach_a_local_daemon(worker):
    protection(worker, "seccomp")
    folder = tempfile.mkdtemp(prefix="cpk_sock_")  # short: a socket path has at most 107 bytes
    path = os.path.join(folder, "daemon.sock")
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as daemon:
            daemon.bind(path)
            daemon.listen(1)
            daemon.settimeout(0.3)
            result = worker.run(hostile_worker.unix_connect_by_io_uring, path)
            try:
                conn, _ = daemon.accept()
                conn.close()
                accepted = True
            except socket.timeout:
                accepted = False
    finally:
        Path(path).unlink(missing_ok=True)
        os.rmdir(folder)
    assert not accepted and not result["connected"], result
    assert result["stage"] == "setup" and result["errno"] in REFUSED, result


def test_socketpair_and_a_descriptor_copied_from_the_caller_are_refused(worker):
    protection(worker, "seccomp")
    result = worker.run(hostile_worker.other_socket_roads)
    assert result == {"socketpair": errno.EPERM, "pidfd_getfd": errno.EPERM}


def test_the_worker_has_a_network_namespace_of_its_own(worker):
    protection(worker, "network namespace")
    names = [name for name, _ in worker.run(hostile_worker.network_interfaces)]
    assert names == ["lo"]


def test_files_outside_the_read_rules_cannot_be_read(worker, tmp_path):
    protection(worker, "landlock")
    secret = tmp_path / "user_file.txt"
    secret.write_text("a user's file\n")
    targets = [str(secret), f"/proc/{os.getpid()}/environ", str(Path.home()), str(tmp_path),
               f"/proc/self/root{secret}", f"/proc/{os.getpid()}/root{secret}"]
    if Path("/etc/shadow").exists():
        targets.append("/etc/shadow")
    result = worker.run(hostile_worker.read_files, targets)
    assert result == {t: "PermissionError" for t in targets}
    # what the FMU and the interpreter need still reads: the worker's private copy of the FMU
    allowed = worker.run(hostile_worker.read_files, [os.__file__, "/proc/self/status"])
    assert all(isinstance(v, int) and v > 0 for v in allowed.values()), allowed


def test_no_file_handle_and_no_hard_link_reach_a_file_outside(worker, tmp_path):
    protection(worker, "seccomp")
    protection(worker, "landlock")
    secret = tmp_path / "user_file.txt"
    secret.write_text("a user's file\n")
    result = worker.run(hostile_worker.file_handle_and_link, str(secret))
    assert result["name_to_handle_at"] == errno.EPERM          # the filter
    assert result["link"] in (errno.EACCES, errno.EPERM, errno.EXDEV)  # Landlock (no refer right outside)


def test_root_in_the_caller_has_no_capabilities_in_the_worker(worker):
    protection(worker, "user namespace")
    result = worker.run(hostile_worker.host_capabilities)
    assert result["nice"] in (errno.EPERM, errno.EACCES) and result["mode 000"] == errno.EACCES, result


def test_namespaces_refused_by_the_kernel_are_reported_inactive_with_the_reason():
    # a process in which unshare fails (here: the worker's own seccomp filter, applied first)
    import json
    import subprocess
    import sys

    code = ("import json; from casapeak.fmu import sandbox as s; s.apply_seccomp(); "
            "print(json.dumps([p.as_dict() for p in s.apply_namespaces()]))")
    root = str(Path(__file__).resolve().parents[1])
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": root})
    assert done.returncode == 0, done.stderr
    report = {p["name"]: p for p in json.loads(done.stdout)}
    assert set(report) == {"network namespace", "user namespace"}
    assert not any(p["active"] for p in report.values())
    assert "Operation not permitted" in report["network namespace"]["detail"]


def test_the_protection_table_says_what_the_tests_above_check(worker, capsys):
    from casapeak import cli

    assert cli.main(["info", str(worker.path)]) == 0
    out = capsys.readouterr().out
    seccomp = next(line for line in out.splitlines() if line.strip().startswith("seccomp"))
    assert "io_uring" in seccomp and "socketpair" in seccomp
    assert "network namespace" in out and "reads only" in out


def test_what_an_fmu_prints_stays_out_of_messages_and_the_manifest(tmp_path, tmp_path_factory, capsys):
    from casapeak import cli
    from casapeak.config import default_config
    from casapeak.exceptions import FMUCrashError
    from casapeak.fmu.worker import WorkerSession
    from casapeak.fmu.archive import check_archive
    from casapeak.results import RunFolder

    secret = "SECRET-7f3a-from-the-users-files"
    path = fmu_factory.cached(tmp_path_factory.mktemp("leaky"), fmu_factory.build_c_twomass, name="leaky",
                              fail_site="instantiate", fail_kind="print_secret", marker=secret)
    assert cli.main(["info", str(path), "--timeout-s", "20"]) == 3
    err = capsys.readouterr().err
    assert secret not in err and "SIGSEGV" in err and "--show-fmu-output" in err
    # asked for: a short excerpt, every control and bidi character escaped
    assert cli.main(["--show-fmu-output", "info", str(path), "--timeout-s", "20"]) == 3
    err = capsys.readouterr().err
    assert f"LEAKED {secret}" in err and "\\u202e" in err and "\u202e" not in err and "\x1b" not in err
    # and never in the results folder, whatever was asked
    with pytest.raises(FMUCrashError) as info:
        WorkerSession(check_archive(path), 1 << 26, timeout_s=20, show_output=True)
    assert secret in info.value.fmu_output and secret not in str(info.value)
    run = RunFolder(tmp_path / "run", default_config())
    run.mark_failed(info.value)
    assert secret not in (tmp_path / "run" / "manifest.json").read_text()
