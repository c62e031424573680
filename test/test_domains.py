"""conftest.new_domain_id: the per-test ROS domain ids wrap around their block, skip the Makefile
default and never hand out an id a live process is still on (no rclpy: pure process checks)."""
import itertools
import subprocess
import sys

import conftest
import pytest


@pytest.fixture
def fresh_block(monkeypatch):
    monkeypatch.setattr(conftest, "_domain_offsets", itertools.count(0))
    monkeypatch.setattr(conftest, "DOMAIN_BLOCK", 4)


def test_ids_wrap_around_the_block_and_skip_the_makefile_default(fresh_block, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "39")  # block 40..43 holds the Makefile's 42
    got = [conftest.new_domain_id() for _ in range(6)]
    assert got == [40, 41, 43, 40, 41, 43]


def test_an_id_with_a_live_process_on_it_is_skipped(fresh_block, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "150")
    env = {"ROS_DOMAIN_ID": "152", "PATH": "/usr/bin:/bin"}
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], env=env)
    try:
        conftest.wait_for(lambda: conftest.live_processes("ROS_DOMAIN_ID=152"), 30, "the holder to start")
        assert [conftest.new_domain_id() for _ in range(4)] == [151, 153, 154, 151]
    finally:
        holder.kill()
        holder.wait()
    assert conftest.new_domain_id() == 152  # free again once its process is gone


def test_a_full_block_and_a_base_too_high_are_refused_by_name(fresh_block, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "229")
    with pytest.raises(RuntimeError, match="ROS_DOMAIN_ID=229: the test block 230..233 goes past 232"):
        conftest.new_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", "160")
    held = [subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"],
                             env={"ROS_DOMAIN_ID": str(d), "PATH": "/usr/bin:/bin"}) for d in range(161, 165)]
    try:
        for d in range(161, 165):
            conftest.wait_for(lambda d=d: conftest.live_processes(f"ROS_DOMAIN_ID={d}"), 30, f"holder {d}")
        try:
            got = conftest.new_domain_id()
        except RuntimeError as e:
            assert "every ROS domain id of the test block 161..164 has a live process" in str(e), e
        else:  # say what was seen: a full make test saw this once (session 10), never reproduced
            pytest.fail(f"new_domain_id gave {got} with every id of 161..164 held; the holders' exit "
                        f"codes {[p.poll() for p in held]}, their live processes per id "
                        f"{ {d: conftest.live_processes(f'ROS_DOMAIN_ID={d}') for d in range(161, 165)} }, "
                        f"their pids {[p.pid for p in held]}")
    finally:
        for p in held:
            p.kill()
            p.wait()
