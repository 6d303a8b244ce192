"""The test session's clean-up of Fast DDS port files (the root conftest.py): a port file that came
during the session and no live process maps is removed; one a live process maps, or one from before
the session, is left alone."""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT_CONFTEST = Path(__file__).resolve().parents[4] / "conftest.py"


@pytest.fixture
def cleanup():
    spec = importlib.util.spec_from_file_location("agv_root_conftest", ROOT_CONFTEST)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_orphaned_port_files_go_and_held_ones_stay(cleanup, tmp_path):
    if not os.path.isdir(cleanup.SHM):
        pytest.skip("no /dev/shm here")
    tag = 90000 + os.getpid() % 9000
    before, orphan, mutex, held = (f"fastrtps_port{tag}{i}" for i in ("0", "1", "1_mutex", "2"))
    mutex = "sem." + mutex
    paths = {name: Path(cleanup.SHM) / name for name in (before, orphan, mutex, held)}
    holder = None
    try:
        paths[before].write_bytes(bytes(4096))
        cleanup._ports_before.update(cleanup.port_files())         # the session starts here
        for name in (orphan, mutex, held):
            paths[name].write_bytes(bytes(4096))
        holder = subprocess.Popen(
            [sys.executable, "-c", "import mmap, sys, time; f = open(sys.argv[1], 'r+b'); "
             "m = mmap.mmap(f.fileno(), 4096); print('mapped', flush=True); time.sleep(60)", str(paths[held])],
            stdout=subprocess.PIPE, text=True)
        assert holder.stdout.readline().strip() == "mapped"
        assert held in cleanup.mapped_shm_files()
        assert cleanup.remove_orphaned_port_files() >= 2
        assert not paths[orphan].exists() and not paths[mutex].exists()
        assert paths[held].exists() and paths[before].exists()
    finally:
        if holder is not None:
            holder.kill()
            holder.wait()
        for p in paths.values():
            p.unlink(missing_ok=True)
