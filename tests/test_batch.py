"""p3d batch on a real local Dask cluster of two worker processes.

Sessions are copies of the sample (512×384, eight views) run through decode → cloud
(→ register for the first test); the truth each batch is held to is ``p3d run`` on a copy
alone: the same unit keys and the same output digests in every stamp.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from support import ROOT, SAMPLE, copy_session

from pipeline import actions
from pipeline.batch.run import local_cluster, run_batch
from pipeline.batch.summary import key_figures, summary_rows, write_batch_html
from pipeline.errors import SessionError
from pipeline.locking import SessionBusyError, session_lock
from pipeline.stages import read_stamp
from pipeline.unit_locks import shared_session_lock, unit_lock

distributed = pytest.importorskip("distributed")

STAGES = ["decode", "cloud", "register"]


def stamps(session: Path) -> dict[str, tuple[str, dict[str, str]]]:
    """Stamp file (relative) → (unit key, output digests): what two runs must agree on."""
    out = {}
    for path in sorted((session / "work").glob("*/*.stamp.json")):
        stamp = read_stamp(path)
        out[path.relative_to(session).as_posix()] = (stamp["key"], stamp["outputs"])
    return out


def leftovers(session: Path) -> list[Path]:
    return sorted(p for p in session.rglob("*") if ".tmp-" in p.name)


def corrupt(session: Path) -> Path:
    """Truncate one image of view 002 to half its length (its PNG header stays whole)."""
    path = session / "views" / "002" / "07.png"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


@pytest.fixture(scope="module")
def client():
    from distributed import Client

    with local_cluster(2, 1) as cluster, Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[str, tuple[str, dict[str, str]]]:
    """The stamps of ``p3d run`` (decode → register) on one copy of the sample alone."""
    session = copy_session(SAMPLE, tmp_path_factory.mktemp("alone") / "s")
    actions.run(session, STAGES)
    return stamps(session)


def only(reference, stages):
    return {k: v for k, v in reference.items() if k.split("/")[1] in stages}


def test_batch_equals_p3d_run_and_a_bad_session_fails_alone(client, reference, tmp_path):
    good = [copy_session(SAMPLE, tmp_path / f"good{i}") for i in range(2)]
    bad = copy_session(SAMPLE, tmp_path / "bad")
    broken = corrupt(bad)

    result = run_batch([good[0], bad, good[1]], STAGES, client=client)

    for session in good:
        assert stamps(session) == reference
    assert result.failed == [1]
    assert result.exit_code == SessionError.exit_code
    error = result.session_error(1)
    assert str(broken) in error and "truncated" in error and "\n" not in error
    # The pre-flight checks find the truncated PNG before any unit runs (as for `p3d run`), so
    # no unit of that session computed anything; the others' did.
    by_unit = {(o.stage, o.view): o.status for o in result.outcomes if o.session == 1}
    assert all(status != "computed" for status in by_unit.values()), by_unit
    assert not (bad / "work" / "decode").exists() or not any((bad / "work" / "decode").glob("*.npz"))
    # Nothing half-written: the failed unit has no stamp and no output, no temporary is left.
    assert not (bad / "work" / "decode" / "view-002.stamp.json").exists()
    assert not (bad / "work" / "decode" / "view-002.npz").exists()
    assert not (bad / "work" / "register").exists()
    assert not any(leftovers(s) for s in (*good, bad))
    # The views of one session spread over both workers.
    pids = {o.pid for o in result.outcomes if o.session == 0 and o.stage == "decode"}
    assert len(pids) == 2
    rows = {(r[0], r[1]): r for r in summary_rows(result)}
    assert rows[(str(good[0]), "decode")][2:5] == ["8", "0", "0"]
    assert not any(row[2] not in ("", "0") for key, row in rows.items() if key[0] == str(bad)), rows

    page = write_batch_html(result, tmp_path / "batch.html").read_text(encoding="utf-8")
    assert page.count('class="ok"') == 2 and page.count('class="bad"') == 1
    assert "truncated" in page
    figures = key_figures(good[0])
    assert figures["register: views registered"] == "8"
    assert figures["decode: observations"] in page

    # A rerun recomputes nothing that is fresh; the bad session fails its pre-flight again.
    again = run_batch([good[0], bad, good[1]], STAGES, client=client)
    assert {o.status for o in again.outcomes if o.session != 1} == {"fresh"}
    assert again.failed == [1] and str(broken) in again.session_error(1)
    assert [o.name for o in again.outcomes if o.session == 1 and o.status == "computed"] == []


def test_a_worker_killed_mid_run_is_replaced_and_the_batch_finishes(client, reference, tmp_path):
    sessions = [copy_session(SAMPLE, tmp_path / f"s{i}") for i in range(2)]
    pids = client.run(os.getpid)
    done: dict = {}
    batch = threading.Thread(target=lambda: done.update(result=run_batch(sessions, ["decode", "cloud"], client=client)))
    batch.start()
    killed = None
    deadline = time.monotonic() + 120
    while killed is None and time.monotonic() < deadline and batch.is_alive():
        busy = [addr for addr, keys in client.processing().items() if keys and addr in pids]
        if busy and any((s / "work" / "decode").is_dir() for s in sessions):
            killed = pids[busy[0]]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    batch.join(300)
    assert killed is not None, "no worker was seen running a unit"
    result = done["result"]
    assert result.failed == [], [result.session_error(i) for i in result.failed]
    for session in sessions:
        assert stamps(session) == only(reference, ("decode", "cloud"))
        assert leftovers(session) == []
    client.wait_for_workers(2, timeout=120)  # the nanny starts a new one
    assert killed not in client.run(os.getpid).values()


def test_two_batches_on_overlapping_sessions_compute_each_unit_once(client, reference, tmp_path):
    a, b, c = (copy_session(SAMPLE, tmp_path / n) for n in "abc")
    results: dict = {}

    def batch(name, sessions):
        results[name] = run_batch(sessions, ["decode", "cloud"], client=client)

    threads = [
        threading.Thread(target=batch, args=("one", [a, b])),
        threading.Thread(target=batch, args=("two", [b, c])),
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    one, two = results["one"], results["two"]
    assert one.failed == [] and two.failed == []
    for session in (a, b, c):
        assert stamps(session) == only(reference, ("decode", "cloud"))
        assert leftovers(session) == []
    # Session b was in both: each of its units was computed by one batch and found fresh by the other.
    b_one = {(o.stage, o.view): o.status for o in one.outcomes if o.session == 1}
    b_two = {(o.stage, o.view): o.status for o in two.outcomes if o.session == 0}
    assert b_one.keys() == b_two.keys() and len(b_one) == 16
    assert all(sorted((b_one[u], b_two[u])) == ["computed", "fresh"] for u in b_one)


def test_a_batch_waits_for_p3d_run_on_the_same_session(client, reference, tmp_path):
    session = copy_session(SAMPLE, tmp_path / "s")
    done: dict = {}
    with session_lock(session):  # what `p3d run` holds for its whole run
        batch = threading.Thread(target=lambda: done.update(result=run_batch([session], ["decode"], client=client)))
        batch.start()
        time.sleep(3.0)
        assert not list((session / "work").glob("decode/*")), "a unit ran beside p3d run"
        assert batch.is_alive()
    batch.join(300)
    assert done["result"].failed == []
    assert stamps(session) == only(reference, ("decode",))

    # Run again with --report: nothing recomputed, the report written and linked from batch.html.
    again = run_batch([session], ["decode"], client=client, reports=True)
    assert {o.status for o in again.outcomes} == {"fresh"} and again.report_errors == {}
    assert (session / "report.html").is_file()
    page = write_batch_html(again, tmp_path / "batch.html").read_text(encoding="utf-8")
    assert '<a href="s/report.html">' in page
    # The same through --scheduler: an existing cluster, named by its address.
    remote = run_batch([session], ["decode"], scheduler=client.scheduler.address)
    assert {o.status for o in remote.outcomes} == {"fresh"} and remote.cluster.endswith("(2 workers)")


def test_unit_tasks_share_the_session_lock_and_exclude_p3d_run(tmp_path):
    session = copy_session(SAMPLE, tmp_path / "s")
    with shared_session_lock(session), shared_session_lock(session, wait=False):
        with pytest.raises(SessionBusyError):
            with session_lock(session, wait=False):
                pass
    with session_lock(session), pytest.raises(SessionBusyError):
        with shared_session_lock(session, wait=False):
            pass
    # One holder per unit: a second waits until the first lets go.
    order = []
    with unit_lock(session, "decode", 3):
        waiter = threading.Thread(target=lambda: (unit_lock(session, "decode", 3).__enter__(), order.append("second")))
        waiter.start()
        time.sleep(0.3)
        order.append("first done")
    waiter.join(10)
    assert order == ["first done", "second"]
    with unit_lock(session, "decode", 4), unit_lock(session, "cloud", 3):
        pass  # other units are not held up


def test_cli_reports_sessions_that_cannot_run_without_starting_a_cluster(tmp_path):
    bad = copy_session(SAMPLE, tmp_path / "bad")
    (bad / "session.json").write_text("{ not json", encoding="utf-8")
    missing = tmp_path / "nowhere"
    page = tmp_path / "out" / "batch.html"
    page.parent.mkdir()
    run = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "batch", str(bad), str(missing), "--to", "cloud", "--html", str(page)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert run.returncode == SessionError.exit_code, run.stderr
    assert f"failed: {bad}: {bad / 'session.json'}" in run.stderr
    assert f"failed: {missing}:" in run.stderr
    assert "0 of 2 sessions ok" in run.stdout
    assert page.is_file() and page.read_text(encoding="utf-8").count('class="bad"') == 2


def test_the_cli_does_not_load_dask_until_a_batch_runs():
    code = "import sys, pipeline.cli; sys.exit(int(any(m in sys.modules for m in ('dask', 'distributed'))))"
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=False).returncode == 0
