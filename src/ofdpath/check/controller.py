"""The time a program takes on the controller itself: LinuxCNC 2.9's own trajectory planner,
run headless (issue 17).

:func:`controller_time` runs a G-code program, unchanged but for its feed words, through the
simulator of the ``linuxcnc-uspace`` package and returns the time the trajectory planner takes
from the first move to the last, counted in the controller's servo cycles (never the wall
clock). The simulated machine is the :class:`~ofdpath.machine.machines.Machine`: joints X Y Z
A C, identity kinematics (``trivkins``; the programs are in machine coordinates, SPEC §4),
zero offsets, the machine's velocity and acceleration limits on every axis and joint, every
position limit out of the way, the planner's blending and look-ahead at LinuxCNC's defaults.

Running K × faster than real time. The feed override cannot do it (the planner caps it at
100 % inside parabolic blends), so the whole controller is scaled instead: the program's F
words (G94 mm/min and G93 1/min alike) and every velocity limit × K, every acceleration × K²,
the servo, trajectory and task periods / K (and the arc-blend ramp frequency × K, dwells / K).
The planner then computes, cycle by cycle, the same positions as the unscaled controller, so
the number of servo cycles is the real one and the time is cycles × the real servo period.
K = 10 agrees with K = 1 to the servo cycle (bench/bench_time_lcnc.py).

How it runs. The processes the ``linuxcnc`` script would start are started here, one by one,
so that each one is known by its id and stopped by it: ``linuxcncsvr`` (the NML channels),
``rtapi_app`` (by the first ``halcmd loadrt``; as root it needs a fallback uid, ``RTAPI_UID``,
and a socket, ``RTAPI_FIFO_PATH``, in a directory that uid can write), ``io``, the HAL file
written here (motion, kinematics, the position loop-back, a ``sampler`` of the joints and the
program line every servo cycle), ``milltask``; ``halsampler`` writes the samples to a file and
a short driver in the system interpreter (the only one with the ``linuxcnc`` module) turns the
machine on, moves it to ``start`` by MDI, runs the program and waits for its end. Every
process carries a marker in its environment; whatever happens (an error, a timeout, an
interrupt) they are all stopped by id, the realtime threads with ``halcmd stop`` and
``unload all``, and the shared memory they leave is removed. LinuxCNC's shared memory keys are
fixed, so one controller runs at a time on a machine: a lock file serialises the callers.

The planner's look-ahead is only as deep as the queue the task keeps filled; the driver polls
the queue depth, and ``ControllerTime.starved_polls`` counts the polls where it was shallower
than the planner's optimisation depth while more moves were still to come (a measurement that
the wall clock could have changed; 0 in every run so far).
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import pwd
import re
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path

import numpy as np

from ofdpath._types import FloatArray
from ofdpath.errors import ControllerError, ProgramError
from ofdpath.machine.gcode import read_program
from ofdpath.machine.machines import Machine, load_machine

__all__ = ["controller_time", "ControllerTime", "linuxcnc_missing", "linuxcnc_lock", "linuxcnc_in_use",
           "scale_feeds", "program_start", "SPEEDUP", "SERVO_PERIOD_S"]

BIN = Path("/usr/bin")
SYSTEM_PYTHON = BIN / "python3"
NML_FILE = Path("/usr/share/linuxcnc/linuxcnc.nml")
RTMOD_DIR = Path("/usr/lib/linuxcnc/modules")
LOCK_PATH = Path(tempfile.gettempdir()) / "ofdpath-linuxcnc.lock"
HAL_KEYS = (0x48414C32, 0x90280A48, 0x48484C34)  # HAL, RTAPI and UUID shared memory
MARKER = "OFDPATH_LINUXCNC_RUN"

SPEEDUP = 10  # K: the controller runs K × faster than real time
SERVO_PERIOD_S = 1.0e-3  # the real servo (= trajectory) period
TASK_PERIOD_S = 1.0e-3  # the real task period
ARC_BLEND_RAMP_FREQ_HZ = 100.0  # LinuxCNC's default
OPTIMIZATION_DEPTH = 50  # LinuxCNC's default ARC_BLEND_OPTIMIZATION_DEPTH
FAR_FROM_END = 200  # moves still to come for a shallow queue to count as starving
_POSITION_LIMIT = 1.0e6  # mm and degrees: no soft limit ever stops a program
_SAMPLER_DEPTH = 1 << 17


@dataclass(frozen=True)
class ControllerTime:
    """A program measured on LinuxCNC.

    Attributes
    ----------
    time_s : float
        From the start of the first move to the end of the last, controller time (s).
    cycles : int
        The same in servo cycles.
    servo_period_s : float
        The real servo period; ``time_s = cycles * servo_period_s``.
    speedup : float
        K, how many times faster than real time the controller ran.
    line_time_s : dict of int to float
        Controller time per program line (``motion.program-line`` of every cycle of the
        measured window); lines the planner blended away are absent.
    queue_min : int
        The smallest planner queue the driver saw while more than ``FAR_FROM_END`` moves were
        still to come (-1: never so far from the end).
    starved_polls : int
        Polls that saw the queue shallower than the planner's optimisation depth then.
    polls : int
        Queue polls made (wall clock, about every 5 ms).
    wall_s : float
        Wall time of the whole measurement, start-up and shut-down included.
    """

    time_s: float
    cycles: int
    servo_period_s: float
    speedup: float
    line_time_s: dict[int, float] = field(default_factory=dict)
    queue_min: int = -1
    starved_polls: int = 0
    polls: int = 0
    wall_s: float = 0.0


# --------------------------------------------------------------------------- the program

_COMMENT = re.compile(r"\([^)]*\)|;.*$")
_F_WORD = re.compile(r"([Ff])\s*([-+]?(?:\d+\.?\d*|\.\d+))")
_P_WORD = re.compile(r"([Pp])\s*([-+]?(?:\d+\.?\d*|\.\d+))")
_DWELL = re.compile(r"(?<![\d.])[Gg]0*4(?![\d.])")


def _scale_words(code: str, pattern: re.Pattern, factor: Decimal) -> str:
    def repl(m: re.Match) -> str:
        value = Decimal(m.group(2)) * factor
        text = format(value.normalize(), "f")
        return m.group(1) + text

    return pattern.sub(repl, code)


def scale_feeds(text: str, k: float) -> str:
    """The program with every F word × k (G94 and G93 alike) and every G4 dwell / k.

    Comments are left as they are; the arithmetic is decimal, so an integer k shifts the
    printed digits exactly.

    >>> scale_feeds("G1 X1 F600.5 (F1)\\nG4 P2\\n", 10)
    'G1 X1 F6005 (F1)\\nG4 P0.2\\n'
    """
    kd = Decimal(repr(float(k))) if not float(k).is_integer() else Decimal(int(k))
    out = []
    for line in text.split("\n"):
        parts, pos = [], 0
        for m in _COMMENT.finditer(line):
            parts.append((line[pos:m.start()], True))
            parts.append((m.group(0), False))
            pos = m.end()
        parts.append((line[pos:], True))
        code_only = "".join(p for p, is_code in parts if is_code)
        dwell = _DWELL.search(code_only) is not None
        new = []
        for piece, is_code in parts:
            if is_code:
                piece = _scale_words(piece, _F_WORD, kd)
                if dwell:
                    piece = _scale_words(piece, _P_WORD, 1 / kd)
            new.append(piece)
        out.append("".join(new))
    return "\n".join(out)


def program_start(text: str, machine: Machine | str = "haas-vf2tr") -> FloatArray | None:
    """Joints just before the program's first descent (the first rapid that lowers Z), or None.

    Moving the machine there before the program starts leaves out the approach from wherever
    the machine stood (the header's G0 to safe Z, the table's turn and the XY rapid to the
    first point), which ``machining_time`` does not count either: it starts at safe Z above
    the first point.
    """
    moves = read_program(text, machine=machine)
    j, rapid = moves.joints, moves.rapid
    for i in range(1, len(j)):
        if rapid[i] and j[i, 2] < j[i - 1, 2] - 1e-9:
            return j[i - 1].copy()
    return None


# --------------------------------------------------------------------------- configuration


def linuxcnc_missing() -> str | None:
    """Why LinuxCNC cannot run here (one line), or None when it can."""
    for name in ("linuxcncsvr", "milltask", "io", "halcmd", "halsampler", "rtapi_app"):
        if not os.access(BIN / name, os.X_OK):
            return f"LinuxCNC is not installed ({BIN / name} missing; Debian package linuxcnc-uspace)"
    if not NML_FILE.is_file() or not (RTMOD_DIR / "motmod.so").is_file():
        return f"LinuxCNC is not installed ({NML_FILE} or {RTMOD_DIR}/motmod.so missing)"
    if not os.access(SYSTEM_PYTHON, os.X_OK):
        return f"{SYSTEM_PYTHON} is missing (LinuxCNC's Python module lives in it)"
    try:
        r = subprocess.run([str(SYSTEM_PYTHON), "-c", "import linuxcnc"], capture_output=True,
                           timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"{SYSTEM_PYTHON} cannot run ({exc})"
    if r.returncode != 0:
        return f"the linuxcnc Python module is missing from {SYSTEM_PYTHON}"
    return None


def _fmt(x: float) -> str:
    return repr(float(x))


def _ini(d: Path, machine: Machine, k: float, servo_ns: int) -> str:
    vmax = np.asarray(machine.vmax, dtype=float) * k
    amax = np.asarray(machine.amax, dtype=float) * k * k
    letters = machine.axis_names
    coords = "".join(letters)
    lin_v = float(np.linalg.norm(vmax[:3]))
    lin_a = float(np.linalg.norm(amax[:3]))
    lines = [
        "[EMC]", "VERSION = 1.1", "MACHINE = ofdpath", f"NML_FILE = {NML_FILE}", "",
        "[DISPLAY]", "DISPLAY = dummy", "MAX_FEED_OVERRIDE = 1.0", "",
        "[TASK]", "TASK = milltask", f"CYCLE_TIME = {_fmt(TASK_PERIOD_S / k)}", "",
        "[RS274NGC]", f"PARAMETER_FILE = {d / 'sim.var'}", "",
        "[EMCMOT]", "EMCMOT = motmod", "COMM_TIMEOUT = 2.0", f"SERVO_PERIOD = {servo_ns}", "",
        "[EMCIO]", "EMCIO = io", "CYCLE_TIME = 0.100", f"TOOL_TABLE = {d / 'tool.tbl'}", "",
        "[HAL]", f"HALFILE = {d / 'machine.hal'}", "",
        "[TRAJ]", f"COORDINATES = {' '.join(letters)}", "LINEAR_UNITS = mm",
        "ANGULAR_UNITS = degree",
        f"DEFAULT_LINEAR_VELOCITY = {_fmt(float(vmax[:3].min()))}",
        f"MAX_LINEAR_VELOCITY = {_fmt(lin_v)}",
        f"DEFAULT_LINEAR_ACCELERATION = {_fmt(lin_a)}",
        f"MAX_LINEAR_ACCELERATION = {_fmt(lin_a)}",
        f"ARC_BLEND_RAMP_FREQ = {_fmt(ARC_BLEND_RAMP_FREQ_HZ * k)}",
        "NO_FORCE_HOMING = 1", "",
        "[KINS]", "JOINTS = 5", f"KINEMATICS = trivkins coordinates={coords}", "",
    ]
    for i, a in enumerate(letters):
        kind = "LINEAR" if i < 3 else "ANGULAR"
        limits = [f"MAX_VELOCITY = {_fmt(vmax[i])}", f"MAX_ACCELERATION = {_fmt(amax[i])}",
                  f"MIN_LIMIT = {-_POSITION_LIMIT:g}", f"MAX_LIMIT = {_POSITION_LIMIT:g}"]
        lines += [f"[AXIS_{a}]", *limits, ""]
        lines += [f"[JOINT_{i}]", f"TYPE = {kind}", *limits, "FERROR = 1e9",
                  "MIN_FERROR = 1e9", "HOME_SEQUENCE = 0", ""]
    return "\n".join(lines)


def _hal(machine: Machine, servo_ns: int) -> str:
    coords = "".join(machine.axis_names)
    lines = [
        f"loadrt trivkins coordinates={coords}",
        f"loadrt motmod servo_period_nsec={servo_ns} traj_period_nsec={servo_ns} num_joints=5",
        f"loadrt sampler depth={_SAMPLER_DEPTH} cfg=sbfffff",
        "addf motion-command-handler servo-thread",
        "addf motion-controller servo-thread",
        "addf sampler.0 servo-thread",
        "setp sampler.0.enable 0",
        "net program-line motion.program-line => sampler.0.pin.0",
        "net in-position motion.in-position => sampler.0.pin.1",
    ]
    for i in range(5):
        lines.append(f"net j{i}-pos joint.{i}.motor-pos-cmd => joint.{i}.motor-pos-fb "
                     f"sampler.0.pin.{i + 2}")
    lines += [
        "net estop-loop iocontrol.0.user-enable-out => iocontrol.0.emc-enable-in",
        "net tool-prep-loop iocontrol.0.tool-prepare => iocontrol.0.tool-prepared",
        "net tool-change-loop iocontrol.0.tool-change => iocontrol.0.tool-changed",
    ]
    return "\n".join(lines) + "\n"


# The driver runs in the system interpreter (the only one with LinuxCNC's module). It prints
# one JSON line: {"polls": [[queue, motion_line], ...]} or {"error": "..."}.
_DRIVER = r'''
import json, subprocess, sys, time
import linuxcnc

prog, start, halcmd = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3]
s, c, e = linuxcnc.stat(), linuxcnc.command(), linuxcnc.error_channel()


def done(**kw):
    print(json.dumps(kw), flush=True)
    sys.exit(0)


def errors():
    while True:
        m = e.poll()
        if not m:
            return
        kind, text = m
        if kind in (linuxcnc.NML_ERROR, linuxcnc.OPERATOR_ERROR):
            done(error=" ".join(str(text).split()))


def wait(cond, what, limit=20.0):
    t0 = time.monotonic()
    while True:
        s.poll()
        errors()
        if cond():
            return
        if time.monotonic() - t0 > limit:
            done(error="LinuxCNC did not " + what + " within %g s" % limit)
        time.sleep(0.002)


def idle():
    return s.interp_state == linuxcnc.INTERP_IDLE and s.queue == 0 and s.inpos


def setp(value):
    subprocess.run([halcmd, "setp", "sampler.0.enable", value], check=True, timeout=20)


def until(send, cond, what, limit=30.0):
    # The task may not act on a command sent while it is still starting: send it again.
    t0 = time.monotonic()
    while True:
        send()
        c.wait_complete(2)
        t1 = time.monotonic()
        while time.monotonic() - t1 < 1.0:
            s.poll()
            errors()
            if cond():
                return
            time.sleep(0.005)
        if time.monotonic() - t0 > limit:
            done(error="LinuxCNC did not " + what + " within %g s" % limit)


until(lambda: c.state(linuxcnc.STATE_ESTOP_RESET),
      lambda: s.task_state == linuxcnc.STATE_ESTOP_RESET, "leave estop")
until(lambda: c.state(linuxcnc.STATE_ON), lambda: s.task_state == linuxcnc.STATE_ON,
      "turn the machine on")
until(lambda: c.mode(linuxcnc.MODE_MDI), lambda: s.task_mode == linuxcnc.MODE_MDI,
      "enter MDI mode")
if start:
    c.mdi("G21 G90 G94 G0 " + " ".join(a + "%.6f" % v for a, v in start))
    c.wait_complete(10)
    axes = [("XYZABCUVW".index(a), v) for a, v in start]
    wait(lambda: idle() and all(abs(s.position[i] - v) < 1e-6 for i, v in axes),
         "reach the start position", 600.0)
until(lambda: c.mode(linuxcnc.MODE_AUTO), lambda: s.task_mode == linuxcnc.MODE_AUTO,
      "enter AUTO mode")
c.program_open(prog)
c.wait_complete(10)
errors()
setp("1")
c.auto(linuxcnc.AUTO_RUN, 0)
run = c.serial
wait(lambda: s.echo_serial_number >= run, "take the program")
polls = []
while True:
    s.poll()
    errors()
    polls.append((s.queue, s.motion_line))
    if s.interp_state == linuxcnc.INTERP_IDLE and s.queue == 0:
        break
    time.sleep(0.005)
time.sleep(0.05)
errors()
setp("0")
done(polls=polls)
'''


# --------------------------------------------------------------------------- processes


class _Run:
    """The processes of one controller, all known by id and stopped in :meth:`close`."""

    def __init__(self, tmp: Path, env: dict[str, str]):
        self.tmp = tmp
        self.env = env
        self.children: list[subprocess.Popen] = []
        self.log = open(tmp / "linuxcnc.log", "ab")

    def _call(self, args: list[str], timeout: float) -> tuple[int, bytes, bytes]:
        # Output to files, not pipes: the daemons some commands start (linuxcncsvr, io,
        # rtapi_app) keep the descriptors open long after the command itself has returned.
        with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
            try:
                rc = subprocess.run(args, env=self.env, cwd=self.tmp, stdin=subprocess.DEVNULL,
                                    stdout=out, stderr=err, timeout=timeout).returncode
            except subprocess.TimeoutExpired:
                raise ControllerError(f"LinuxCNC: {Path(args[0]).name} {' '.join(args[1:3])} "
                                      "timed out") from None
            out.seek(0)
            err.seek(0)
            o, e = out.read(), err.read()
        self.log.write(o + e)
        self.log.flush()
        return rc, o, e

    def halcmd(self, *args: str, timeout: float = 30.0, check: bool = True) -> str:
        rc, o, e = self._call([str(BIN / "halcmd"), *args], timeout)
        if check and rc != 0:
            raise ControllerError(f"LinuxCNC failed to start: halcmd {' '.join(args[:2])}: "
                                  f"{_last_line(e or o)}")
        return o.decode(errors="replace")

    def spawn(self, args: list[str], stdout=None) -> subprocess.Popen:
        p = subprocess.Popen(args, env=self.env, cwd=self.tmp, stdin=subprocess.DEVNULL,
                             stdout=stdout if stdout is not None else self.log,
                             stderr=self.log, start_new_session=True)
        self.children.append(p)
        return p

    def run(self, args: list[str], timeout: float) -> None:
        rc, o, e = self._call(args, timeout)
        if rc != 0:
            raise ControllerError(f"LinuxCNC failed to start: {Path(args[0]).name}: "
                                  f"{_last_line(e or o)}")

    def marked(self) -> list[int]:
        """Ids of the live processes that carry this run's marker."""
        tag = f"{MARKER}={self.tmp}".encode() + b"\0"
        me = os.getpid()
        pids = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit() or int(entry.name) == me:
                continue
            try:
                if tag in (entry / "environ").read_bytes():
                    pids.append(int(entry.name))
            except OSError:
                continue
        return pids

    def close(self) -> None:
        for p in reversed(self.children):  # the driver, halsampler, milltask
            _stop(p.pid, p)
        if (self.tmp / "rtapi").exists():
            for args in (("stop",), ("unload", "all")):
                try:
                    self.halcmd(*args, timeout=20, check=False)
                except ControllerError:
                    pass
            try:
                self._call([str(BIN / "rtapi_app"), "exit"], timeout=20)
            except (OSError, ControllerError):
                pass
        rest = self.marked()  # io, linuxcncsvr, a stuck rtapi_app
        for pid in rest:
            _signal(pid, signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        while any(_alive(pid) for pid in rest) and time.monotonic() < deadline:
            time.sleep(0.05)
        for pid in self.marked():
            _signal(pid, signal.SIGKILL)
        _remove_stale_memory()
        self.log.close()


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[-1].split()[0] != "Z"


def _stop(pid: int, proc: subprocess.Popen | None, grace: float = 5.0) -> None:
    """SIGTERM, then SIGKILL after ``grace`` seconds; reaps our own children."""
    if proc is not None and proc.poll() is not None:
        return
    _signal(pid, signal.SIGTERM)
    deadline = time.monotonic() + grace
    while time.monotonic() < deadline:
        if proc is not None:
            if proc.poll() is not None:
                return
        elif not _alive(pid):
            return
        time.sleep(0.05)
    _signal(pid, signal.SIGKILL)
    if proc is not None:
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass


def _last_line(data: bytes) -> str:
    lines = [ln.strip() for ln in data.decode(errors="replace").splitlines() if ln.strip()]
    return lines[-1] if lines else "no message"


def _shm_segments() -> list[tuple[int, int]]:
    """(key, processes attached) of the System V shared memory segments."""
    try:
        out = subprocess.run(["ipcs", "-m"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.TimeoutExpired):
        return []
    segs = []
    for line in out.splitlines():
        f = line.split()
        if len(f) >= 6 and f[0].startswith("0x"):
            try:
                segs.append((int(f[0], 16), int(f[5])))
            except ValueError:
                continue
    return segs


def _linuxcnc_keys() -> set[int]:
    keys = set(HAL_KEYS)
    try:
        for line in NML_FILE.read_text().splitlines():
            f = line.split()
            if len(f) >= 9 and f[0] == "B" and f[2] == "SHMEM":
                keys.add(int(f[8], 0))
    except (OSError, ValueError):
        pass
    return keys


def _remove_stale_memory() -> None:
    """Remove LinuxCNC's shared memory that no process holds any more."""
    keys = _linuxcnc_keys()
    for key, attached in _shm_segments():
        if key in keys and attached == 0:
            subprocess.run(["ipcrm", "-M", hex(key)], capture_output=True, timeout=10)


def _reap_orphans() -> None:
    """Stop the processes of earlier measurements that outlived them (their owner was killed
    before it could stop them) and remove their directories.

    Called with the lock held: the lock's holder is the only measurement running on this
    machine, so every live process that carries a run's marker belongs to a dead run.
    """
    tag = (MARKER + "=").encode()
    me = os.getpid()
    found: dict[int, str] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == me:
            continue
        try:
            env = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        for var in env:
            if var.startswith(tag):
                found[int(entry.name)] = var[len(tag):].decode(errors="replace")
    if not found:
        return
    for pid in found:
        _signal(pid, signal.SIGTERM)
    deadline = time.monotonic() + 5.0
    while any(_alive(pid) for pid in found) and time.monotonic() < deadline:
        time.sleep(0.05)
    for pid in found:
        if _alive(pid):
            _signal(pid, signal.SIGKILL)
    for d in set(found.values()):
        if Path(d).name.startswith("ofdpath-lcnc-"):
            shutil.rmtree(d, ignore_errors=True)
    time.sleep(0.2)
    _remove_stale_memory()


def linuxcnc_in_use() -> bool:
    keys = _linuxcnc_keys()
    return any(key in keys and attached > 0 for key, attached in _shm_segments())


class _TaskDied(ControllerError):
    """The task process exited while the program ran."""


class _TermAsError:
    """SIGTERM raises ControllerError while a measurement runs (in the main thread), so that the
    controller's processes are stopped on the way out instead of being left running."""

    def __init__(self):
        self.old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            def handler(signum, frame):
                raise ControllerError("LinuxCNC: measurement stopped by SIGTERM")
            self.old = signal.signal(signal.SIGTERM, handler)
        return self

    def __exit__(self, *exc):
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)


class _Lock:
    def __init__(self, timeout_s: float):
        self.timeout_s = timeout_s
        self.fd = -1

    def __enter__(self):
        self.fd = os.open(LOCK_PATH, os.O_RDWR | os.O_CREAT, 0o666)
        deadline = time.monotonic() + self.timeout_s
        while True:
            try:
                fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return self
            except BlockingIOError:
                if time.monotonic() > deadline:
                    os.close(self.fd)
                    raise ControllerError(f"LinuxCNC: another measurement held {LOCK_PATH} "
                                          f"for more than {self.timeout_s:g} s") from None
                time.sleep(0.2)

    def __exit__(self, *exc):
        fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)


def linuxcnc_lock(timeout_s: float = 1800.0) -> _Lock:
    """The lock every LinuxCNC process on this machine is run under (a context manager).

    :func:`controller_time` holds it for a whole measurement. Anything else that runs a
    LinuxCNC program must hold it too: LinuxCNC's standalone interpreter ``rs274`` run while the
    controller runs kills the controller's task with SIGBUS (seen in 5 runs of 8 with rs274 in
    a loop beside them; never with the lock).
    """
    return _Lock(timeout_s)


def _fallback_uid() -> int:
    for var in ("RTAPI_UID", "SUDO_UID"):
        v = os.environ.get(var, "")
        if v.isdigit() and int(v) > 0:
            return int(v)
    try:
        return pwd.getpwnam("nobody").pw_uid
    except KeyError:
        return 65534


# --------------------------------------------------------------------------- measuring


def controller_time(program: str, machine: Machine | str = "haas-vf2tr", *,
                    start: FloatArray | None = None, speedup: float = SPEEDUP,
                    servo_period_s: float = SERVO_PERIOD_S, timeout_s: float = 900.0,
                    lock_timeout_s: float = 1800.0, keep: Path | None = None
                    ) -> ControllerTime:
    """The time LinuxCNC's trajectory planner takes to run ``program`` on ``machine``.

    Parameters
    ----------
    program : str
        G-code text (as :func:`ofdpath.machine.gcode.write_program` writes it; any program
        LinuxCNC's interpreter accepts), machine coordinates, ending in M2 or M30.
    machine : Machine or str
        Gives the axis letters and the velocity and acceleration limits.
    start : (5,) float, optional
        Joints the machine is moved to (by MDI, before the measured window) first; default
        where LinuxCNC starts, all zero. :func:`program_start` gives the point before the
        first descent.
    speedup : float
        K, see the module docstring.
    servo_period_s : float
        The real servo period, the resolution of the result.
    timeout_s : float
        Wall-time limit of the whole run; past it everything is stopped and
        :class:`ControllerError` raised.
    lock_timeout_s : float
        How long to wait for another measurement on this machine to finish.
    keep : Path, optional
        Copy the run's directory (INI, HAL, program, samples, logs) there.

    Raises
    ------
    ControllerError
        LinuxCNC is not installed, fails to start, rejects the program or runs past the
        timeout (one line).
    """
    missing = linuxcnc_missing()
    if missing:
        raise ControllerError(missing)
    mach = load_machine(machine)
    k = float(speedup)
    if not (math.isfinite(k) and k > 0):
        raise ControllerError(f"speedup must be positive, got {speedup!r}")
    servo_ns = int(round(servo_period_s / k * 1e9))
    if servo_ns < 10_000 or abs(servo_ns * k * 1e-9 - servo_period_s) > 1e-12:
        raise ControllerError(f"servo period {servo_period_s:g} s / {k:g} must be a whole "
                              "number of ns of at least 10 µs")
    try:
        moves = read_program(program, machine=mach)
    except ProgramError as exc:
        raise ControllerError(f"LinuxCNC: {exc}") from None
    move_lines = np.sort(moves.line)
    wall0 = time.monotonic()
    with _Lock(lock_timeout_s), _TermAsError():
        _reap_orphans()
        if linuxcnc_in_use():
            raise ControllerError("LinuxCNC is already running on this machine (its shared "
                                  "memory is attached); stop it first")
        for attempt in range(2):
            _remove_stale_memory()
            tmp = Path(tempfile.mkdtemp(prefix="ofdpath-lcnc-"))
            try:
                result = _measure(tmp, program, mach, k, servo_ns, start, timeout_s, wall0)
                break
            except _TaskDied as exc:
                # Seen once in many runs: the task process died at start-up with no message.
                # The run is repeated once from scratch; a second death is an error.
                if attempt == 1:
                    raise ControllerError(str(exc)) from None
            finally:
                if keep is not None:
                    shutil.copytree(tmp, keep, dirs_exist_ok=True)
                shutil.rmtree(tmp, ignore_errors=True)
    cycles, line_cycles, polls = result
    period = servo_ns * 1e-9 * k
    queue_min, starved = _starvation(polls, move_lines)
    return ControllerTime(
        time_s=cycles * period, cycles=cycles, servo_period_s=period, speedup=k,
        line_time_s={ln: n * period for ln, n in line_cycles.items()},
        queue_min=queue_min, starved_polls=starved, polls=len(polls),
        wall_s=time.monotonic() - wall0)


def _starvation(polls: list, move_lines: np.ndarray) -> tuple[int, int]:
    if not polls:
        return -1, 0
    q = np.array([p[0] for p in polls], dtype=np.int64)
    line = np.array([p[1] for p in polls], dtype=np.int64)
    remaining = len(move_lines) - np.searchsorted(move_lines, line, side="right")
    far = remaining >= FAR_FROM_END
    if not far.any():
        return -1, 0
    return int(q[far].min()), int((q[far] < OPTIMIZATION_DEPTH).sum())


def _measure(tmp: Path, program: str, mach: Machine, k: float, servo_ns: int,
             start: FloatArray | None, timeout_s: float, wall0: float):
    deadline = wall0 + timeout_s

    def left() -> float:
        r = deadline - time.monotonic()
        if r <= 0:
            raise ControllerError(f"LinuxCNC: no result within {timeout_s:g} s (wall)")
        return r

    os.chmod(tmp, 0o711)
    sock = tmp / "rtapi"
    sock.mkdir()
    env = dict(os.environ)
    env.update({
        MARKER: str(tmp), "INI_FILE_NAME": str(tmp / "machine.ini"), "NMLFILE": str(NML_FILE),
        "HAL_RTMOD_DIR": str(RTMOD_DIR), "RTAPI_FIFO_PATH": str(sock / "fifo"),
        "LINUXCNC_HOME": "/usr", "EMC2_HOME": "/usr", "QUIET_TASK": "1",
        "PATH": f"{BIN}:{env.get('PATH', '')}",
    })
    if os.getuid() == 0:
        uid = _fallback_uid()
        env["RTAPI_UID"] = str(uid)
        os.chown(sock, uid, -1)
    ini = tmp / "machine.ini"
    ini.write_text(_ini(tmp, mach, k, servo_ns))
    (tmp / "machine.hal").write_text(_hal(mach, servo_ns))
    (tmp / "tool.tbl").write_text("T1 P1 D4 ;\n")
    prog = tmp / "program.ngc"
    prog.write_text(scale_feeds(program, k))
    (tmp / "driver.py").write_text(_DRIVER)
    samples = tmp / "samples.txt"

    run = _Run(tmp, env)
    try:
        run.run([str(BIN / "linuxcncsvr"), "-ini", str(ini)], timeout=min(30.0, left()))
        run.halcmd("loadrt", "tpmod", timeout=min(30.0, left()))
        run.halcmd("loadrt", "homemod", timeout=min(30.0, left()))
        run.halcmd("loadusr", "-Wn", "iocontrol", "io", "-ini", str(ini),
                   timeout=min(30.0, left()))
        run.halcmd("-i", str(ini), "-f", str(tmp / "machine.hal"), timeout=min(30.0, left()))
        run.halcmd("start", timeout=min(30.0, left()))
        task = run.spawn([str(BIN / "milltask"), "-ini", str(ini)])
        t0 = time.monotonic()
        while "inihal" not in run.halcmd("list", "comp", timeout=min(30.0, left())).split():
            if task.poll() is not None:
                raise ControllerError("LinuxCNC failed to start: milltask exited: "
                                      f"{_last_line((tmp / 'linuxcnc.log').read_bytes())}")
            if time.monotonic() - t0 > 30.0:
                raise ControllerError("LinuxCNC failed to start: milltask not ready in 30 s")
            left()
            time.sleep(0.1)
        sampler = run.spawn([str(BIN / "halsampler"), "-c", "0", str(samples)])
        start_words = []
        if start is not None:
            js = np.asarray(start, dtype=np.float64).reshape(5)
            start_words = [(a, float(v)) for a, v in zip(mach.axis_names, js)]
        with open(tmp / "driver.out", "wb") as out:
            driver = run.spawn([str(SYSTEM_PYTHON), str(tmp / "driver.py"), str(prog),
                                json.dumps(start_words), str(BIN / "halcmd")], stdout=out)
            # The driver cannot tell a task that died from one that is busy (its status
            # channel keeps the last values): watch the task from here.
            while driver.poll() is None:
                if task.poll() is not None:
                    raise _TaskDied(
                        f"LinuxCNC: milltask exited (status {task.returncode}) while running "
                        f"the program: {_last_line((tmp / 'linuxcnc.log').read_bytes())}")
                left()
                time.sleep(0.05)
        text = (tmp / "driver.out").read_text(errors="replace").strip().splitlines()
        try:
            reply = json.loads(text[-1]) if text else {}
        except json.JSONDecodeError:
            reply = {}
        if "error" in reply:
            raise ControllerError(f"LinuxCNC: {reply['error']}")
        if "polls" not in reply:
            raise ControllerError("LinuxCNC: the driver ended without a result: "
                                  f"{_last_line((tmp / 'linuxcnc.log').read_bytes())}")
        # Wait for halsampler to empty the FIFO, then stop it (it flushes on SIGTERM).
        while True:
            depth = run.halcmd("getp", "sampler.0.curr-depth", timeout=min(30.0, left()))
            if int(depth.split()[0]) == 0:
                break
            if sampler.poll() is not None:
                raise ControllerError("LinuxCNC: halsampler exited early")
            time.sleep(0.05)
        overruns = int(run.halcmd("getp", "sampler.0.overruns").split()[0])
        _stop(sampler.pid, sampler)
        if overruns:
            raise ControllerError(f"LinuxCNC: the sampler lost {overruns} servo cycles")
        cycles, line_cycles = _window(samples)
        return cycles, line_cycles, reply["polls"]
    finally:
        run.close()


def _window(samples: Path) -> tuple[int, dict[int, int]]:
    """Servo cycles from the first move to the last, and per program line, from the samples."""
    text = samples.read_text()
    if "overrun" in text:
        raise ControllerError("LinuxCNC: the sampler lost servo cycles (overrun)")
    data = np.loadtxt(samples, ndmin=2) if text.strip() else np.zeros((0, 7))
    if len(data) < 2:
        return 0, {}
    pos = data[:, 2:7]
    moved = np.flatnonzero(np.any(pos[1:] != pos[:-1], axis=1)) + 1
    if len(moved) == 0:
        return 0, {}
    i0, i1 = int(moved[0]), int(moved[-1])
    lines = data[i0:i1 + 1, 0].astype(np.int64)
    ids, counts = np.unique(lines, return_counts=True)
    return i1 - i0 + 1, {int(a): int(b) for a, b in zip(ids, counts)}
