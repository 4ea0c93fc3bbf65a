"""Boot a user-mode Linux (UML) guest that has SocketCAN, for tests on a host kernel without CAN.

The guest's root is the host's ``/`` read-only through hostfs (kernel ``ro``): the guest sees the host's
venv, package and can-utils at the same paths, but cannot change them. Its only writable host folder is the
results folder ``out_dir`` (mounted at ``/tmp/out`` by ``guest-lib.sh``). The guest's exit status never comes
back through ``linux.uml``; the init script writes files into ``out_dir`` and a missing file means failure.

Two layers:
- :func:`boot` boots any init script (a later systemd tier brings its own init that sources ``guest-lib.sh``).
- :func:`run` boots ``guest-init.sh``, which creates vcan0/vcan1 and runs one command; the vcan tier uses it.

Command line (used by ``tests/run``)::

    python tests/vcan/uml.py --out DIR [--timeout S] [--cwd DIR] [--env K=V]... -- COMMAND ARGS...

exits with the guest command's exit code (1 if the guest gave none, 124 on a timeout).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
GUEST_INIT = HERE / "guest-init.sh"
KERNEL = Path(os.environ.get("SLOPE_UML_KERNEL", "/usr/bin/linux.uml"))
MODULES = Path("/usr/lib/uml/modules")
# What the guest's PATH-less payload starts from; the caller's PATH (venv first) is passed through.
_KEEP_ENV = ("PATH", "VIRTUAL_ENV", "LANG", "LC_ALL", "TZ", "CI")


# ---- FPU state on hosts with AVX-512/AMX: see uml_xstate.c. Guest processes keep to AVX2 and below.
_XSTATE_SHIM_SRC = HERE / "uml_xstate.c"
_GLIBC_NO_AVX512 = ",".join(
    "-" + f
    for f in [
        "AVX512F",
        "AVX512CD",
        "AVX512BW",
        "AVX512DQ",
        "AVX512VL",
        "AVX512_VNNI",
        "AVX512_BF16",
        "AVX512_FP16",
        "AVX512_VBMI",
        "AVX512_VBMI2",
        "AVX512_BITALG",
        "AVX512_VPOPCNTDQ",
        "AVX512_IFMA",
        "AVX512ER",
        "AVX512PF",
        "AVX512_4FMAPS",
        "AVX512_4VNNIW",
        "AVX512_VP2INTERSECT",
        "AMX_BF16",
        "AMX_INT8",
        "AMX_TILE",
    ]
)


def _cc() -> str | None:
    return shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")


def build_xstate_shim(dest_dir: Path) -> Path:
    """Compile uml_xstate.c into dest_dir (needs a C compiler: apt-get install gcc libc6-dev)."""
    cc = _cc()
    if cc is None:
        raise RuntimeError("no C compiler for the UML xstate shim (apt-get install gcc libc6-dev)")
    so = dest_dir / "uml_xstate.so"
    subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(so), str(_XSTATE_SHIM_SRC), "-ldl"], check=True)
    return so


def guest_fpu_env() -> dict[str, str]:
    """Environment for guest processes: no AVX-512 code (its registers are not switched per thread)."""
    env = {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=" + _GLIBC_NO_AVX512, "OPENBLAS_CORETYPE": "Haswell"}
    try:  # numpy accepts only names it dispatches on, and they change between versions
        from numpy._core._multiarray_umath import __cpu_dispatch__  # type: ignore[import-not-found]

        avx512 = [f for f in __cpu_dispatch__ if "512" in f or f in ("X86_V4", "AVX512_SKX")]
        if avx512:
            env["NPY_DISABLE_CPU_FEATURES"] = " ".join(avx512)
    except ImportError:
        pass
    return env


@dataclass(frozen=True)
class Boot:
    """What the host saw of one guest boot (the guest's own results are files in out_dir)."""

    out_dir: Path
    console_log: Path
    elapsed_s: float
    timed_out: bool
    kernel_rc: int | None  # linux.uml's exit status: says nothing about the guest's payload


@dataclass(frozen=True)
class GuestRun:
    """Result of :func:`run`: the payload's exit code (None when the guest wrote none) and its output."""

    boot: Boot
    rc: int | None
    output: str
    setup_error: str | None


def unavailable_reason() -> str | None:
    """Why a UML guest cannot be booted here, or None when it can."""
    if not (KERNEL.is_file() and os.access(KERNEL, os.X_OK)):
        return f"no UML kernel at {KERNEL} (apt-get install user-mode-linux)"
    if not MODULES.is_dir() or not any(MODULES.glob("*/kernel/drivers/net/can/vcan.ko")):
        return f"no vcan.ko under {MODULES}/*/kernel (apt-get install user-mode-linux)"
    if _cc() is None:
        return "no C compiler for the UML xstate shim (apt-get install gcc libc6-dev)"
    return None


def _check_path(p: Path) -> str:
    s = str(p)
    if not p.is_absolute() or any(c.isspace() for c in s) or '"' in s:
        raise ValueError(f"guest path must be absolute without spaces or quotes: {s!r}")
    return s


def boot(
    init: Path,
    out_dir: Path,
    *,
    timeout_s: float,
    mem: str = "1G",
    echo: bool = True,
    echo_prefix: str = "guest| ",
    host_paths: Sequence[Path] = (),
) -> Boot:
    """Boot ``linux.uml`` with ``init`` as PID 1 and the host root read-only; wait at most ``timeout_s``.

    The console goes to ``out_dir/console.log`` (and to stdout when ``echo``). On a timeout the whole
    ``linux.uml`` process group is killed. ``out_dir`` must exist; the guest gets it as ``$SLOPE_OUT``.
    ``host_paths`` are host folders the guest needs even if they sit under its tmpfs mounts (/tmp, /run):
    guest-lib.sh mounts them read-only from the host.
    """
    reason = unavailable_reason()
    if reason is not None:
        raise RuntimeError(reason)
    out_dir = out_dir.resolve()
    scratch = out_dir / "uml-host"  # UML's own host-side files (memory image, umid dir)
    scratch.mkdir(parents=True, exist_ok=True)
    args = [
        str(KERNEL),
        f"mem={mem}",
        "root=/dev/root",
        "rootfstype=hostfs",
        "rootflags=/",
        "ro",  # SAFETY: never make the guest root writable
        f"init={_check_path(init.resolve())}",
        f"umid=slope{os.getpid()}",
        f"uml_dir={_check_path(scratch)}",
        "con=null",
        "con0=fd:0,fd:1",
        "quiet",
        f"SLOPE_OUT={_check_path(out_dir)}",
    ]
    hidden = sorted({_check_path(p.resolve()) for p in host_paths if _under_tmpfs(p.resolve())})
    if hidden:
        args.append("SLOPE_HOST_RO=" + ":".join(hidden))
    assert "rw" not in args
    env = {
        "PATH": os.environ.get("PATH", "/usr/bin:/bin"),
        "TMPDIR": _memory_dir(scratch, mem),
        "HOME": str(scratch),
        "LD_PRELOAD": str(build_xstate_shim(scratch)),
    }
    console_log = out_dir / "console.log"
    t0 = time.monotonic()
    timed_out = False
    with console_log.open("wb") as log:
        proc = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,  # its own process group, so a hang can be killed as a whole
        )
        assert proc.stdout is not None
        os.set_blocking(proc.stdout.fileno(), False)
        deadline = t0 + timeout_s
        pending = b""
        while True:
            chunk = _read_some(proc.stdout.fileno())
            if chunk:
                log.write(chunk)
                log.flush()
                if echo:
                    pending = _echo(pending + chunk, echo_prefix)
                continue
            if chunk is None:  # EOF
                break
            if time.monotonic() > deadline:
                timed_out = True
                break
            time.sleep(0.02)
        if timed_out:
            _kill_group(proc)
        try:
            kernel_rc: int | None = proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            _kill_group(proc)
            kernel_rc = proc.wait(timeout=10)
        _kill_group(proc)  # leftover UML helper processes, if any
        if echo and pending:
            _echo(pending + b"\n", echo_prefix)
    shutil.rmtree(scratch, ignore_errors=True)
    return Boot(out_dir, console_log, time.monotonic() - t0, timed_out, kernel_rc)


def _under_tmpfs(p: Path) -> bool:
    return any(p == Path(d) or Path(d) in p.parents for d in ("/tmp", "/run", "/var"))


def _memory_dir(fallback: Path, mem: str) -> str:
    """Where linux.uml keeps the guest's memory file: /dev/shm (tmpfs, fast) when it has room."""
    units = {"K": 2**10, "M": 2**20, "G": 2**30}
    need = int(mem[:-1]) * units[mem[-1].upper()] if mem[-1:].upper() in units else int(mem)
    try:
        if os.access("/dev/shm", os.W_OK) and shutil.disk_usage("/dev/shm").free > need * 1.5:
            return "/dev/shm"
    except OSError:
        pass
    return str(fallback)


def _read_some(fd: int) -> bytes | None:
    """Bytes available on fd, b'' when none right now, None at EOF."""
    try:
        data = os.read(fd, 65536)
    except BlockingIOError:
        return b""
    return data if data else None


# Boot messages of every UML boot here that say nothing about the run (they stay in console.log).
_NOISE = ("SELinux: ", "mmapper_init - find_iomem failed", "Failed to initialize ubd device")


def _echo(buf: bytes, prefix: str) -> bytes:
    *lines, rest = buf.split(b"\n")
    for line in lines:
        if line.decode(errors="replace").startswith(_NOISE):
            continue
        sys.stdout.write(prefix + line.decode(errors="replace").rstrip("\r") + "\n")
    sys.stdout.flush()
    return rest


def _kill_group(proc: subprocess.Popen[bytes]) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)


def run(
    command: Sequence[str],
    out_dir: Path,
    *,
    cwd: Path,
    env: Mapping[str, str] | None = None,
    timeout_s: float = 900.0,
    echo: bool = True,
) -> GuestRun:
    """Run ``command`` in a fresh guest that has vcan0 and vcan1 up; ``out_dir`` is emptied first."""
    out_dir = out_dir.resolve()
    if out_dir.exists():
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True)
    guest_env = {k: os.environ[k] for k in _KEEP_ENV if k in os.environ}
    guest_env.update(
        {
            "HOME": "/tmp/home",
            "TMPDIR": "/tmp",
            "PYTHONDONTWRITEBYTECODE": "1",
            "PYTHONUNBUFFERED": "1",
            "HYPOTHESIS_STORAGE_DIRECTORY": "/tmp/hypothesis",
            "MPLCONFIGDIR": "/tmp/mpl",
            "SLOPE_GUEST": "uml",
            "SLOPE_ARTIFACTS": "/tmp/out/artifacts",
            "OPENBLAS_NUM_THREADS": "1",
        }
    )
    guest_env.update(guest_fpu_env())
    guest_env.update(env or {})
    lines = ["set -e", "mkdir -p /tmp/home"]
    lines += [f"export {k}={shlex.quote(v)}" for k, v in guest_env.items()]
    lines += [f"cd {shlex.quote(str(cwd.resolve()))}", "set +e", "exec " + shlex.join(command), ""]
    (out_dir / "payload.sh").write_text("\n".join(lines))
    needed = [cwd, Path(sys.prefix), Path(sys.base_prefix)]
    needed += [Path(v) for v in (guest_env.get("VIRTUAL_ENV"),) if v]
    b = boot(GUEST_INIT, out_dir, timeout_s=timeout_s, echo=echo, host_paths=needed)
    rc_file = out_dir / "rc"
    rc = int(rc_file.read_text().strip()) if rc_file.is_file() else None
    out_file = out_dir / "output.log"
    output = out_file.read_text(errors="replace") if out_file.is_file() else ""
    setup_file = out_dir / "setup-failed"
    setup_error = setup_file.read_text().strip() if setup_file.is_file() else None
    return GuestRun(b, rc, output, setup_error)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="host results folder (emptied), writable in guest")
    p.add_argument("--cwd", type=Path, default=Path.cwd(), help="working directory inside the guest")
    p.add_argument("--timeout", type=float, default=900.0, help="kill the guest after this many seconds")
    p.add_argument("--env", action="append", default=[], metavar="K=V", help="extra guest environment")
    p.add_argument("--quiet", action="store_true", help="do not echo the guest console")
    p.add_argument("command", nargs="+", help="command to run in the guest (after --)")
    a = p.parse_args(argv)
    env = dict(kv.split("=", 1) for kv in a.env)
    r = run(a.command, a.out, cwd=a.cwd, env=env, timeout_s=a.timeout, echo=not a.quiet)
    where = f"results in {r.boot.out_dir}"
    if r.boot.timed_out:
        print(f"uml: guest TIMED OUT after {a.timeout:.0f} s and was killed; {where}", file=sys.stderr)
        return 124
    if r.rc is None:
        why = r.setup_error or "guest wrote no exit code (crashed or failed to boot; see console.log)"
        print(f"uml: FAILED: {why}; {where}", file=sys.stderr)
        tail = r.boot.console_log.read_text(errors="replace").splitlines()[-30:]
        print("\n".join("console| " + t for t in tail), file=sys.stderr)
        return 1
    print(f"uml: guest ran {r.boot.elapsed_s:.1f} s, command exit code {r.rc}; {where}")
    return r.rc


if __name__ == "__main__":
    sys.exit(main())
