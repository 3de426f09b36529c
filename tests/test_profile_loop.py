"""tools/profile_loop.py's pure core: folded stacks into buckets per process, perf's samples, the
messages per step and the flame graph, on small synthetic inputs; and the command's --help."""

from __future__ import annotations

import re
from collections import Counter

import pytest

from tools import cli
from tools import profile_loop as pl

CALLBACK = ("thread (11): Thread-1 (pyo3-closure)", "Thread.run (threading.py:982)",
            "Bus.subscribe.<locals>.on_sample (shared/bus.py:428)")
LINES = {("services/sim/core.py", 245): "        mujoco.mj_step(self.model, self.data)\n",
         ("shared/robot.py", 130): "        tau = pin.rnea(self.model, self.data, q, v, a).copy()\n",
         ("services/recorder/__main__.py", 390): "            time.sleep(0.01)\n"}


def line_of(path: str, line: int) -> str:
    return LINES.get((path, line), "        x = y + 1\n")


FOLDED = "\n".join([
    # the sim's step under the bus callback, with native frames: MuJoCo
    ";".join([*CALLBACK, "SimShell.on_command (services/sim/__main__.py:177)",
              "Simulator.step (services/sim/core.py:245)", "mj_step (mujoco/libmujoco.so.3)"]) + " 30",
    # a codec calling numpy: numpy's time
    ";".join([*CALLBACK, "Message.decode (shared/messages.py:447)", "frombuffer (numpy/_core/_multiarray_umath.so)"])
    + " 10",
    # the codec's own Python: CDR
    ";".join([*CALLBACK, "Message.decode (shared/messages.py:447)"]) + " 20",
    # a put: the wrapper calling into zenoh's native code
    ";".join([*CALLBACK, "Publisher._send (shared/bus.py:140)", "_RNvMio4wake (zenoh/zenoh.abi3.so)",
              "write (libc.so.6)"]) + " 25",
    # the callback thread idle in zenoh's receive: waiting, though zenoh frames are on it
    ";".join([*CALLBACK[:2], "_RNv5flume4recv (zenoh/zenoh.abi3.so)", "_RNv4park (zenoh/zenoh.abi3.so)",
              "syscall (libc.so.6)"]) + " 100",
    # back from native code, waiting for the GIL (a futex wait under it): the GIL
    ";".join([*CALLBACK[:2], "_RNvSuspendGIL4drop (zenoh/zenoh.abi3.so)", "pthread_cond_timedwait (libc.so.6)"])
    + " 5",
    # Pinocchio seen only from the calling line (no native frames)
    ";".join(["thread (12): MainThread", "RobotModel.inverse_dynamics (shared/robot.py:130)"]) + " 8",
    # the services' own code
    ";".join(["thread (12): MainThread", "ControllerShell._answer (services/controller/__main__.py:226)"]) + " 2",
    "",
])


def test_parse_folded_sums_repeated_stacks_and_rejects_a_line_without_a_count() -> None:
    stacks = pl.parse_folded(FOLDED + "a;b 3\na;b 4\n")
    assert stacks[("a", "b")] == 7
    assert sum(stacks.values()) == 30 + 10 + 20 + 25 + 100 + 5 + 8 + 2 + 7
    with pytest.raises(pl.BadInput, match="line 2"):
        pl.parse_folded("a;b 1\na;b\n")
    with pytest.raises(pl.BadInput, match="line 1"):
        pl.parse_folded("a;b x\n")


def test_each_stack_goes_to_the_bucket_of_its_innermost_known_frame() -> None:
    got = {n: pl.bucket_of(st, line_of) for st, n in pl.parse_folded(FOLDED).items()}
    assert got == {30: "MuJoCo mj_step", 10: "numpy", 20: "CDR encode / decode", 25: "zenoh-python put / callback",
                   100: pl.WAITING, 5: pl.GIL, 8: "Pinocchio", 2: pl.OTHER}


def test_calling_lines_decide_without_native_frames() -> None:
    step = ("Thread.run (threading.py:982)", "Simulator.step (services/sim/core.py:245)")
    assert pl.bucket_of(step, line_of) == "MuJoCo mj_step"
    assert pl.bucket_of(step, lambda f, n: "") == pl.OTHER   # the same frame on an unknown line
    assert pl.bucket_of(("writer_loop (services/recorder/__main__.py:390)",), line_of) == pl.WAITING
    # a callback thread seen without native frames, idle in zenoh's receive
    assert pl.bucket_of(CALLBACK[:2], line_of) == pl.WAITING


def test_aggregate_gives_shares_busy_shares_and_thread_time_per_step() -> None:
    b = pl.aggregate(Counter({st: n for st, n in pl.parse_folded(FOLDED).items()}))
    assert b.total == 200
    assert b.samples[pl.WAITING] == 100 and b.busy == 100
    assert b.share("MuJoCo mj_step") == pytest.approx(30 / 200)
    assert b.busy_share("MuJoCo mj_step") == pytest.approx(30 / 100)
    assert b.busy_share(pl.WAITING) == 0.0
    # 30 samples at 200 Hz = 0.15 s of one thread, over 1,000 steps = 150 µs a step
    assert b.us_per_step("MuJoCo mj_step", 200, 1000) == pytest.approx(150.0)
    assert set(b.by_thread) == {"Thread-1 (pyo3-closure)", "MainThread"}
    assert sum(b.by_thread["MainThread"].values()) == 10
    with pytest.raises(ValueError, match="steps > 0"):
        b.us_per_step("numpy", 200, 0)


def test_perf_lines_by_thread_kind_library_and_kernel_work() -> None:
    text = "\n".join([
        "          python 100/100      7fe6 _PyEval_EvalFrameDefault (/usr/lib/libpython3.11.so.1.0)",
        "            rx-0 100/103  ffffffff813d finish_task_switch.isra.0 ([kernel.kallsyms])",
        "            rx-1 100/104  ffffffff813e tcp_sendmsg_locked ([kernel.kallsyms])",
        "            tx-0 100/105      7fe7 zenoh::net::route_data (/venv/lib/python3.11/zenoh/zenoh.abi3.so)",
        "          python 100/100      7fe8 mj_solPrimal (/venv/lib/python3.11/site-packages/mujoco/libmujoco.so.3)",
        "[ perf record: Captured 5 samples ]",
    ])
    s = pl.parse_perf(text)
    assert sum(s.values()) == 5
    by_bucket: Counter[tuple[str, str]] = Counter()
    for (thread, bucket, _), n in s.items():
        by_bucket[(thread, bucket)] += n
    assert by_bucket == Counter({("python", "Python interpreter (libpython)"): 1, ("rx", pl.KERNEL_SWITCH): 1,
                                 ("rx", pl.KERNEL_NET): 1, ("tx", "zenoh (Rust, native)"): 1,
                                 ("python", "MuJoCo"): 1})   # not libpython: the path has python3.11 in it


def test_messages_per_step_count_a_process_topics_once() -> None:
    per_topic = {"joint_states": 1000, "controller/command": 1000, "clock": 100}
    got = pl.message_counts(["joint_states", "clock", "clock"], ["controller/command"], per_topic, 1000)
    assert got == {"sent_per_step": pytest.approx(1.1), "received_per_step": pytest.approx(1.0)}
    with pytest.raises(ValueError, match="steps > 0"):
        pl.message_counts([], [], per_topic, 0)


def test_flame_graph_frames_are_as_wide_as_their_samples() -> None:
    stacks: Counter[tuple[str, ...]] = Counter({("root", "a"): 75, ("root", "b"): 25})
    svg = pl.flame_svg(stacks, "t", width=1000, classify=lambda st: st[-1])
    widths = {m.group(1): float(m.group(2)) for m in
              re.finditer(r"<title>(\w+): \d+ samples[^<]*</title><rect [^>]*width=\"([\d.]+)\"", svg)}
    assert widths == {"root": 1000.0, "a": 750.0, "b": 250.0}
    ys = {m.group(1): float(m.group(2)) for m in
          re.finditer(r"<title>(\w+): [^<]*</title><rect x=\"[\d.]+\" y=\"([\d.]+)\"", svg)}
    assert ys["a"] < ys["root"]   # the root at the bottom


def test_the_command_has_help(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["profile-loop", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--duration" in out and "--rate" in out and "--native" in out


def test_full_file_names_are_read_as_the_short_ones() -> None:
    idle = ("thread (11): Thread-1 (pyo3-closure)", "Thread.run (/usr/lib/python3.11/threading.py:982)")
    assert pl.bucket_of(idle, line_of) == pl.WAITING
    wait = ("run (/repo/services/sim/__main__.py:298)", "Event.wait (/usr/lib/python3.11/threading.py:629)")
    assert pl.bucket_of(wait, line_of) == pl.WAITING
    codec = (*idle, "Message.decode (/repo/shared/messages.py:447)")
    assert pl.bucket_of(codec, line_of) == "CDR encode / decode"
