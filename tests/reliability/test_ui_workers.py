"""`tidysim serve --ui-workers 2`: two viser processes share the 3D app's port, participants on
either one finish their study through the same database, and the processes end with their
supervisor however it ends."""

from __future__ import annotations

import asyncio
import signal

import httpx

from benchmarks import viser_load
from benchmarks.bench_ui_capacity import fd_links, listening_pids
from tests.kit.harness import ServeCommand, run_async, wait_until

PARTICIPANTS = 16  # the kernel spreads connections by hash: all 16 on one process is a 1-in-30,000 chance


def alive(pid: int) -> bool:
    """Running (a zombie waiting to be reaped has ended; so has one reaped while we look)."""
    try:
        status = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return status != "Z"


def serving(pids: list[int], port: int) -> dict[int, int]:
    """Established connections on `port` per process."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in open(table).read().splitlines()[1:]:
            fields = line.split()
            if int(fields[1].rsplit(":", 1)[1], 16) == port and fields[3] == "01":  # ESTABLISHED
                inodes.add(f"socket:[{fields[9]}]")
    # (fd_links: a viser process opens and closes other descriptors, its REST calls', meanwhile)
    return {pid: len(fd_links(pid) & inodes) for pid in pids}


def test_two_viser_processes_share_the_port_and_die_with_the_supervisor(tmp_path) -> None:
    server = ServeCommand(f"sqlite:///{tmp_path / 'tidysim.db'}", tmp_path / "data", "--ui-workers", "2")
    try:
        assert any("3D app processes:  2" in line for line in server.banner), server.banner
        key = server.stdout.readline().split()[2]
        wait_until(server.healthy, 120, "the REST API")
        wait_until(
            lambda: len(listening_pids(server.proc.pid, server.ui_port)) == 2,
            120,
            "two viser processes listening on the 3D app's port",
        )
        viser_pids = listening_pids(server.proc.pid, server.ui_port)
        assert server.proc.pid not in viser_pids  # the supervisor serves no tab itself
        with httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {key}"}, timeout=60) as http:
            http.post(
                "/api/studies",
                json={
                    "name": "split",
                    "title": "Split",
                    "scenes": ["abstract_2"],
                    "consent_text": "Test.",
                    "instructions": "Arrange.",
                },
            ).raise_for_status()
            urls = [viser_load.enrol(http, "split") for _ in range(PARTICIPANTS)]

            async def everyone() -> tuple[dict[int, int], list[viser_load.ViserTab]]:
                tabs = await viser_load.open_all(urls)  # each with every object placed
                spread = serving(viser_pids, server.ui_port)
                assert all(await asyncio.gather(*(viser_load.next_scene(tab) for tab in tabs)))  # Finish
                await asyncio.gather(*(tab.close() for tab in tabs))
                return spread, tabs

            spread, tabs = run_async(everyone())
            assert sum(spread.values()) == PARTICIPANTS and min(spread.values()) > 0, spread
            assert all(tab.markdown_shown(viser_load.FINISHED) for tab in tabs)
            participants = http.get("/api/studies/split/participants").json()
        assert sorted(p["state"] for p in participants) == ["finished"] * PARTICIPANTS
        # Like a crash or an OOM kill of the supervisor: nothing may keep serving the port.
        server.proc.send_signal(signal.SIGKILL)
        server.proc.wait(10)
        wait_until(lambda: not any(alive(pid) for pid in viser_pids), 30, "the viser processes to exit")
    finally:
        server.stop()
