"""The SQLite knowledge store: persistence, provenance, migrations, crash safety, bundles."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
import textwrap

import pytest

from visnav.errors import DataFormatError
from visnav.teaching.procedures import Provenance, TaughtPiece
from visnav.teaching.store import (
    MIGRATIONS,
    SCHEMA_VERSION,
    KnowledgeStore,
    read_bundle,
    save_bundle,
)


def piece(name, kind="elevator_pose", value=None, how="pointing+laser_fit", confidence=0.8):
    prov = Provenance("2026-12-12T10:00:00+00:00", how, {"residual_m": 0.01}, confidence)
    return TaughtPiece(name, kind, value if value is not None else {"pose": [1.0, 2.0, 0.5]}, prov)


def test_pieces_persist_with_provenance(tmp_path):
    db = tmp_path / "k.sqlite"
    with KnowledgeStore(db) as store:
        store.put("office", piece("elevator_f1"))
        store.put("office", piece("route_to_hall", "route", {"waypoints_xy_m": [[0, 0], [3, 4]]}, "guiding"))
        store.put("campus", piece("elevator_f1", value={"pose": [9.0, 9.0, 0.0]}))
    with KnowledgeStore(db) as store:
        got = store.load("office")
        assert set(got) == {"elevator_f1", "route_to_hall"}
        p = got["elevator_f1"]
        assert p.value == {"pose": [1.0, 2.0, 0.5]}
        assert p.provenance.how == "pointing+laser_fit" and p.provenance.confidence == pytest.approx(0.8)
        assert p.provenance.evidence == {"residual_m": 0.01}
        assert store.get("campus", "elevator_f1").value["pose"][0] == 9.0
        assert store.scopes() == ["campus", "office"]


def test_re_teaching_supersedes_and_revoke_keeps_history():
    store = KnowledgeStore(":memory:")
    store.put("s", piece("b", value={"v": 1}))
    store.put("s", piece("b", value={"v": 2}))
    assert store.get("s", "b").value == {"v": 2}
    assert store.revoke("s", "b", "did not light")
    assert store.get("s", "b") is None and not store.revoke("s", "b", "again")
    hist = store.history("s", "b")
    assert [h["revoked_reason"] for h in hist] == ["superseded", "did not light"]


def test_schema_is_versioned_and_migrates_an_old_database(tmp_path):
    db = tmp_path / "old.sqlite"
    conn = sqlite3.connect(db)  # a version-1 database, as an earlier visnav wrote it
    conn.execute(
        "CREATE TABLE schema_migrations (version INTEGER PRIMARY KEY, description TEXT NOT NULL, "
        "applied_at TEXT NOT NULL)"
    )
    conn.executescript(MIGRATIONS[0][2])
    conn.execute("INSERT INTO schema_migrations VALUES (1, 'v1', 'then')")
    conn.execute(
        "INSERT INTO pieces (scope, name, kind, value_json, taught_at, how, evidence_json, confidence, "
        "stored_at) VALUES ('s', 'e', 'elevator_pose', '{\"pose\": [0, 0, 0]}', 't', 'pointing', '{}', "
        "0.5, 't')"
    )
    conn.commit()
    conn.close()
    with KnowledgeStore(db) as store:
        assert store.schema_version == SCHEMA_VERSION == 2
        assert store.get("s", "e").value == {"pose": [0, 0, 0]}  # the old row survived
        assert store.history("s", "e")[0]["origin"] == "taught"
    conn = sqlite3.connect(db)
    conn.execute("INSERT INTO schema_migrations VALUES (99, 'future', 'later')")
    conn.commit()
    conn.close()
    with pytest.raises(DataFormatError, match="newer"):
        KnowledgeStore(db)


def test_not_a_database_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.sqlite"
    bad.write_text("hello, I am not SQLite" * 100)
    with pytest.raises(DataFormatError, match="not a knowledge store"):
        KnowledgeStore(bad)


CRASHING_RUN = textwrap.dedent("""
    import os, signal, sys
    from visnav.teaching.dialogue import ScriptedUser
    from visnav.teaching.engine import TeachingEngine, default_registry
    from visnav.teaching.model import load_task_model
    from visnav.teaching.procedures import Outcome, Provenance, TaughtPiece, utc_now
    from visnav.teaching.store import KnowledgeStore

    class Proc:
        asks_user = True
        def __init__(self, kind): self.kind = kind
        def teach(self, request, context):
            if request.name == sys.argv[2]:
                os.kill(os.getpid(), signal.SIGKILL)  # the power goes off mid-teaching
            return TaughtPiece(request.name, self.kind, {"n": request.name}, Provenance(utc_now(), "test"))

    class Ex:
        def begin_run(self): pass
        def execute(self, call): return Outcome(True)

    kinds = ["route", "elevator_pose", "button_pose_and_view", "panel_pose_and_view"]
    engine = TeachingEngine(load_task_model("take_elevator"), default_registry({k: Proc(k) for k in kinds}),
                            user=ScriptedUser.from_dict({}), executor=Ex(), store=KnowledgeStore(sys.argv[1]),
                            scope="office", strategy="eager")
    engine.run()
""")


def test_a_killed_run_loses_nothing_confirmed(tmp_path):
    db = tmp_path / "k.sqlite"
    script = tmp_path / "crash.py"
    script.write_text(CRASHING_RUN)
    proc = subprocess.run(
        [sys.executable, str(script), str(db), "panel_button_f2"], capture_output=True, timeout=60
    )
    assert proc.returncode == -9, proc.stderr.decode()
    with KnowledgeStore(db) as store:
        kept = set(store.load("office"))
    assert kept == {"route_to_hall", "elevator_f1", "call_button_f1"}  # taught before the crash


def test_an_exception_inside_the_engine_keeps_what_was_taught():
    from visnav.teaching.dialogue import ScriptedUser
    from visnav.teaching.engine import TeachingEngine, default_registry
    from visnav.teaching.model import load_task_model
    from visnav.teaching.procedures import Outcome, utc_now

    class Proc:
        asks_user = True

        def __init__(self, kind):
            self.kind = kind

        def teach(self, request, context):
            if request.name == "call_button_f1":
                raise RuntimeError("camera driver crashed")
            return TaughtPiece(request.name, self.kind, {"n": 1}, Provenance(utc_now(), "test"))

    class Ex:
        def begin_run(self):
            pass

        def execute(self, call):
            return Outcome(True)

    store = KnowledgeStore(":memory:")
    kinds = ["route", "elevator_pose", "button_pose_and_view", "panel_pose_and_view"]
    e = TeachingEngine(
        load_task_model("take_elevator"),
        default_registry({k: Proc(k) for k in kinds}),
        user=ScriptedUser.from_dict({}),
        executor=Ex(),
        store=store,
        scope="o",
    )
    with pytest.raises(RuntimeError):
        e.run()
    assert set(store.load("o")) == {"route_to_hall", "elevator_f1"}
    # the next run resumes: only what is still missing is asked
    e2 = TeachingEngine(
        load_task_model("take_elevator"),
        default_registry({k: Proc(k) for k in kinds}),
        user=ScriptedUser.from_dict({}),
        executor=Ex(),
        store=store,
        scope="o",
    )
    assert e2.plan().missing == ("call_button_f1", "panel_button_f2", "route_to_goal")


def test_bundle_export_import_for_another_robot(tmp_path):
    a = KnowledgeStore(":memory:")
    a.put("office", piece("elevator_f1"))
    a.put("office", piece("approach_b", "approach_pose", {"pose": [0, 0, 0]}, how="derived:approach_pose"))
    bundle = a.export_bundle("office")
    assert [p["name"] for p in bundle["pieces"]] == ["elevator_f1"]  # robot-specific derived pieces left out
    path = save_bundle(tmp_path / "office.json", bundle)
    b = KnowledgeStore(tmp_path / "other_robot.sqlite")
    assert b.import_bundle(read_bundle(path), source=path.name) == 1
    got = b.get("office", "elevator_f1")
    assert got.value == {"pose": [1.0, 2.0, 0.5]} and got.provenance.how == "pointing+laser_fit"
    assert b.history("office")[0]["origin"] == "imported:office.json"


def test_malformed_bundles_are_clear_errors(tmp_path):
    path = tmp_path / "b.json"
    path.write_text('{"format": "visnav-knowledge-bundle",\n "pieces": [\n')
    with pytest.raises(DataFormatError) as info:
        read_bundle(path)
    assert info.value.line is not None
    path.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(DataFormatError, match="not a knowledge bundle"):
        read_bundle(path)
    path.write_text(
        json.dumps({"format": "visnav-knowledge-bundle", "version": 1, "pieces": [{"name": "x"}]})
    )
    with pytest.raises(DataFormatError, match="piece 'x'"):
        read_bundle(path)


def test_processes_opening_one_new_db_at_once_both_migrate_it(tmp_path):
    """Issue 11: two `visnav teach` runs on one new --db raced ("table pieces already exists") because the
    applied migrations were read before the write lock. Four processes open the same new file at the same
    instant (a shared start time), each stores a piece; every one must succeed and the schema be whole. Each
    process lingers 0.3 s after reading the applied versions, so a read outside the lock always races."""
    import time

    db = tmp_path / "new.sqlite"
    start = time.time() + 1.5
    code = textwrap.dedent(
        f"""
        import sqlite3, sys, time

        class Lingering(sqlite3.Connection):
            def execute(self, sql, *args):
                cur = super().execute(sql, *args)
                if sql.startswith("SELECT version FROM schema_migrations"):
                    time.sleep(0.3)
                return cur

        real_connect = sqlite3.connect
        sqlite3.connect = lambda *a, **k: real_connect(*a, factory=Lingering, **k)
        from visnav.teaching.procedures import Provenance, TaughtPiece
        from visnav.teaching.store import KnowledgeStore
        time.sleep(max({start!r} - time.time(), 0.0))
        with KnowledgeStore({str(db)!r}) as store:
            store.put("office", TaughtPiece("p" + sys.argv[1], "route", {{}}, Provenance("t", "guiding")))
        """
    )
    procs = [
        subprocess.Popen([sys.executable, "-c", code, str(k)], stderr=subprocess.PIPE, text=True)
        for k in range(4)
    ]
    errors = [p.communicate(timeout=120)[1] for p in procs]
    assert [p.returncode for p in procs] == [0] * 4, errors
    with KnowledgeStore(db) as store:
        assert store.schema_version == SCHEMA_VERSION
        assert set(store.load("office")) == {"p0", "p1", "p2", "p3"}
    conn = sqlite3.connect(db)
    rows = conn.execute("SELECT version FROM schema_migrations ORDER BY version").fetchall()
    assert [r[0] for r in rows] == [m[0] for m in MIGRATIONS]
