"""The clean-up of Fast DDS port files (agv_bringup.shm, used by the runner and by the test
session's conftest.py): a port file that came after the sweep started and no live process maps is
removed; one a live process maps, one from before, or one just created is left alone. A SIGTERM to
the test session runs the clean-up of the running test and of the session."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from agv_bringup.shm import PortFileSweep, mapped_shm_files, port_files

ROOT = Path(__file__).resolve().parents[4]


def pytest_session(tmp_path: Path, test_file: Path) -> tuple:
    """(command, environment) of a pytest session on ``test_file`` with the repository's conftest.py
    as a plugin, rooted in ``tmp_path``."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return ([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "conftest",
             "--rootdir", str(tmp_path), str(test_file)], env)


def sigterm_the_session_once(tmp_path: Path, test_file: Path, ready, timeout: float) -> tuple:
    """Start a pytest_session on ``test_file``, SIGTERM it once ``ready()`` holds (within
    ``timeout``), and return (its output, its exit status); it is killed if it does not end."""
    command, env = pytest_session(tmp_path, test_file)
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path, env=env)
    try:
        deadline = time.monotonic() + timeout
        while not ready():
            assert proc.poll() is None and time.monotonic() < deadline, proc.stdout.read() if proc.poll() else ""
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return out, proc.returncode


def test_orphaned_port_files_go_and_held_young_and_older_ones_stay(tmp_path):
    shm = str(tmp_path)
    before, orphan, mutex, held, young = ("fastrtps_port70", "fastrtps_port71", "sem.fastrtps_port71_mutex",
                                          "fastrtps_port72", "fastrtps_port73")
    other = "some_other_segment"
    paths = {name: tmp_path / name for name in (before, orphan, mutex, held, young, other)}
    paths[before].write_bytes(bytes(4096))
    sweep = PortFileSweep(shm, min_age_s=0.5)                      # the run starts here
    for name in (orphan, mutex, held, other):
        paths[name].write_bytes(bytes(4096))
    holder = subprocess.Popen(
        [sys.executable, "-c", "import mmap, sys, time; f = open(sys.argv[1], 'r+b'); "
         "m = mmap.mmap(f.fileno(), 4096); print('mapped', flush=True); time.sleep(60)", str(paths[held])],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "mapped"
        assert held in mapped_shm_files(shm)
        assert port_files(shm) == {before, orphan, mutex, held}
        time.sleep(0.6)
        paths[young].write_bytes(bytes(4096))                       # created just now: not yet mapped
        assert sweep.orphans() == [orphan, mutex]
        assert sweep.sweep() == 2
        assert not paths[orphan].exists() and not paths[mutex].exists()
        assert all(paths[n].exists() for n in (before, held, young, other))
    finally:
        holder.kill()
        holder.wait()
    time.sleep(0.6)
    assert sweep.sweep() == 2                                        # the holder is gone, the young one aged
    assert not paths[held].exists() and not paths[young].exists() and paths[before].exists()


def test_a_sigterm_to_the_test_session_runs_the_clean_ups(tmp_path):
    """pytest under the repository's conftest.py gets SIGTERM while a test sleeps: the test's
    finally block and the session's end (the shared-memory line) run, the session stops there
    (the next test does not run) and the exit status is non-zero."""
    marker = tmp_path / "marker"
    test_file = tmp_path / "test_sleeps.py"
    test_file.write_text(textwrap.dedent(f"""
        import time
        from pathlib import Path

        def test_sleeps():
            Path({str(marker)!r}).write_text("started")
            try:
                time.sleep(60)
            finally:
                Path({str(marker)!r}).write_text("cleaned up")

        def test_after():
            Path({str(marker)!r}).write_text("the next test ran")
        """))
    out, returncode = sigterm_the_session_once(
        tmp_path, test_file, lambda: marker.exists() and marker.read_text() == "started", timeout=60)
    assert marker.read_text() == "cleaned up", out
    assert "shared memory" in out, out
    assert returncode != 0, out


def test_at_a_runs_end_a_young_orphan_is_waited_for_and_a_young_held_one_stays(tmp_path):
    """A node killed while it started leaves a port file a moment old: the run's last sweep waits
    until it can be judged and removes it; one a live process maps by then stays."""
    shm = str(tmp_path)
    sweep = PortFileSweep(shm, min_age_s=0.5)
    orphan, held = tmp_path / "fastrtps_port80", tmp_path / "fastrtps_port81"
    orphan.write_bytes(bytes(4096))
    held.write_bytes(bytes(4096))
    holder = subprocess.Popen(
        [sys.executable, "-c", "import mmap, sys, time; f = open(sys.argv[1], 'r+b'); "
         "m = mmap.mmap(f.fileno(), 4096); print('mapped', flush=True); time.sleep(60)", str(held)],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "mapped"
        assert sweep.sweep() == 0 and orphan.exists()                 # too young to judge, without a wait
        assert sweep.sweep(wait_for_young=True) == 1
        assert not orphan.exists() and held.exists()
    finally:
        holder.kill()
        holder.wait()


def test_a_killed_participants_data_segment_and_its_lock_file_go_with_it(tmp_path):
    """A node killed while it started leaves its data segment (0.5 MB) and the lock file beside it,
    which no process maps even while the segment lives: both go once the segment is unmapped, and a
    live participant's lock file stays with its segment."""
    shm = str(tmp_path)
    sweep = PortFileSweep(shm, min_age_s=0.2)
    dead, live = "fastrtps_440d39c2d1721f8f", "fastrtps_c81d861bc4652379"
    for name in (dead, dead + "_el", live, live + "_el", "fastrtps_notasegment"):
        (tmp_path / name).write_bytes(bytes(4096) if not name.endswith("_el") else b"")
    holder = subprocess.Popen(
        [sys.executable, "-c", "import mmap, sys, time; f = open(sys.argv[1], 'r+b'); "
         "m = mmap.mmap(f.fileno(), 4096); print('mapped', flush=True); time.sleep(60)", str(tmp_path / live)],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "mapped"
        time.sleep(0.3)
        assert sweep.orphans() == [dead, dead + "_el"]
        assert sweep.sweep() == 2
        assert {p.name for p in tmp_path.iterdir()} == {live, live + "_el", "fastrtps_notasegment"}
    finally:
        holder.kill()
        holder.wait()


def test_files_only_this_process_holds_are_found_and_removed_at_its_exit(tmp_path):
    """A DDS participant of the test process's own still alive at the end of the session (a test
    that never shut its context down) holds its port: found, and removed when the process exits;
    one another process maps too stays."""
    code = textwrap.dedent("""
        import mmap, subprocess, sys, time
        from pathlib import Path
        from agv_bringup.shm import PortFileSweep
        shm = Path(sys.argv[1])
        sweep = PortFileSweep(str(shm), min_age_s=0.0)
        own, shared = shm / "fastrtps_port81", shm / "fastrtps_port82"
        maps = []
        for path in (own, shared):
            path.write_bytes(bytes(4096))
            f = open(path, "r+b")
            maps.append(mmap.mmap(f.fileno(), 4096))
        other = subprocess.Popen([sys.executable, "-c", "import mmap, sys, time; f = open(sys.argv[1], 'r+b'); "
                                  "m = mmap.mmap(f.fileno(), 4096); print('mapped', flush=True); time.sleep(60)",
                                  str(shared)], stdout=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL, text=True)
        assert other.stdout.readline().strip() == "mapped"
        found = sweep.held_only_here()
        sweep.remove_at_exit(found)
        print(",".join(found), other.pid, flush=True)
    """)
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    found, other_pid = out.stdout.split()
    try:
        assert found == "fastrtps_port81"
        assert not (tmp_path / "fastrtps_port81").exists()           # gone with the process that held it
        assert (tmp_path / "fastrtps_port82").exists()               # another process maps it
    finally:
        os.kill(int(other_pid), signal.SIGKILL)


def test_a_sigterm_during_a_tests_graph_run_stops_the_run_and_the_session(tmp_path):
    """pytest under the repository's conftest.py runs a test whose GraphRun (lane change, lockstep,
    in the test's process) holds SIGINT and SIGTERM: a SIGTERM while its nodes run stops the run
    (RunInterrupted, every node it started gone), and then the session, as a SIGTERM between runs
    does: the next test does not run, the session's end runs, the exit status is non-zero."""
    marker, pids, run_dir = tmp_path / "marker", tmp_path / "pids", tmp_path / "run"
    test_file = tmp_path / "test_runs_a_graph.py"
    test_file.write_text(textwrap.dedent(f"""
        from pathlib import Path

        from agv_bringup.graph import GraphRun, RunOptions

        def test_runs_a_graph():
            run = GraphRun(RunOptions(manoeuvre="lane_change", record=False, quiet=True, duration=60.0,
                                      run_dir={str(run_dir)!r}), Path({str(ROOT)!r}))
            try:
                run.run()
            finally:
                Path({str(pids)!r}).write_text(" ".join(str(p.pid) for p in run.procs.values()))

        def test_after():
            Path({str(marker)!r}).write_text("the next test ran")
        """))
    dia_log = run_dir / "dia_node.log"
    ready_since = []

    def graph_running() -> bool:               # the DIA up a second: the run holds the signals
        if not ready_since and dia_log.exists() and "DIA ready" in dia_log.read_text():
            ready_since.append(time.monotonic())
        return bool(ready_since) and time.monotonic() - ready_since[0] > 1.0
    out, returncode = sigterm_the_session_once(tmp_path, test_file, graph_running, timeout=120)
    assert "interrupted by SIGTERM: every node stopped" in out, out
    assert not marker.exists(), out                                  # the session stopped
    assert "SIGTERM during a run of" in out and "shared memory" in out, out
    assert returncode != 0, out
    started = [int(p) for p in pids.read_text().split()]
    assert len(started) >= 5, started
    alive = [pid for pid in started if Path(f"/proc/{pid}").exists()]
    assert not alive, alive


def test_the_session_names_the_test_that_left_its_ros_context_open():
    """pytest under the repository's conftest.py: one test creates an rclpy context and a node and
    never shuts them down, the one after cleans up after itself. The session's end says its port
    files are still held by the test process, names the first test and not the second, and
    removes them when the process exits."""
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        test_file = tmp_path / "test_contexts.py"
        test_file.write_text(textwrap.dedent("""
            import rclpy
            from rclpy.context import Context

            LEFT = []

            def test_leaves_its_context_open():
                ctx = Context()
                rclpy.init(context=ctx)
                LEFT.append(rclpy.create_node("left_open", context=ctx))

            def test_shuts_its_context_down():
                ctx = Context()
                rclpy.init(context=ctx)
                node = rclpy.create_node("shut_down", context=ctx)
                node.destroy_node()
                rclpy.shutdown(context=ctx)
            """))
        command, env = pytest_session(tmp_path, test_file)
        out = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
                             env=env, timeout=120)
    assert out.returncode == 0, out.stdout
    line = next(ln for ln in out.stdout.splitlines() if "shared memory after the tests" in ln)
    assert "still held by this test process" in line, line
    assert "a test left a ROS context alive: test_contexts.py::test_leaves_its_context_open)" in line, line
    assert "test_shuts_its_context_down" not in line, line
