"""The mission store keeps the front's memory bounded however many missions run."""

from __future__ import annotations

from pliant.web.missions import MissionStatus, MissionStore

ROW = {"t_s": 0.0, "contact_estimate_N": 1.5}


def _run_missions(store: MissionStore, n: int, rows: int = 100) -> None:
    for _ in range(n):
        st = MissionStatus(store.new_id(), "m", state="done")
        st.samples = [dict(ROW, t_s=i * 0.05) for i in range(rows)]
        store.missions[st.id] = st
        # what the runner does when a mission ends
        store.save_log(st)
        store.prune()
        store.save()


def test_store_forgets_beyond_keep_and_logs_move_to_disk(tmp_path):
    store = MissionStore(tmp_path)
    _run_missions(store, MissionStore.KEEP + 30)
    assert len(store.missions) == MissionStore.KEEP
    assert "m1" not in store.missions and f"m{MissionStore.KEEP + 30}" in store.missions
    in_memory = [m.id for m in store.missions.values() if m.samples]
    assert len(in_memory) == MissionStore.KEEP_LOGS
    oldest = next(iter(store.missions.values()))
    assert oldest.samples == [] and oldest.as_dict()["samples"] == 100  # counted, on disk
    assert len(store.load_log(oldest.id)) == 100
    # ids are never reused, and the list and counts survive a restart
    again = MissionStore(tmp_path)
    assert again.new_id() == f"m{MissionStore.KEEP + 31}"
    assert len(again.missions) == MissionStore.KEEP
    assert all(m.as_dict()["samples"] == 100 for m in again.missions.values())


def test_store_in_memory_drops_old_logs():
    store = MissionStore(None)
    _run_missions(store, MissionStore.KEEP + 3, rows=10)
    assert len(store.missions) == MissionStore.KEEP
    kept = [m for m in store.missions.values() if m.samples]
    assert len(kept) == MissionStore.KEEP_LOGS
    dropped = next(iter(store.missions.values()))
    assert store.load_log(dropped.id) == [] and dropped.as_dict()["samples"] == 0


def test_running_mission_is_never_pruned(tmp_path):
    store = MissionStore(tmp_path)
    running = MissionStatus(store.new_id(), "long", state="running")
    running.samples = [ROW] * 10
    store.missions[running.id] = running
    _run_missions(store, MissionStore.KEEP + 5, rows=1)
    assert store.missions[running.id] is running and len(running.samples) == 10
    assert len(store.missions) == MissionStore.KEEP
