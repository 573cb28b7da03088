"""Persistent knowledge: an SQLite store of taught pieces with provenance, and JSON knowledge bundles.

One transaction per taught piece (``synchronous=FULL``): a crash in the middle of teaching loses nothing
that was confirmed before it. The schema is versioned (table ``schema_migrations``); opening an older
database applies the missing migrations in order. Pieces are kept per *scope* (a building, e.g.
``"office"``), with history: re-teaching a piece revokes the old row (``revoked_at``, ``revoked_reason``)
and inserts a new one, so what the robot believed and when stays auditable.

A *bundle* is the JSON export of a scope's current pieces, to give another robot; derived pieces (which
depend on the robot model, e.g. the approach pose from the arm's reach) are left out by default.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from visnav.errors import DataFormatError, DataNotFoundError
from visnav.io import atomic_write_text
from visnav.teaching.procedures import Provenance, TaughtPiece, utc_now

BUNDLE_FORMAT = "visnav-knowledge-bundle"
BUNDLE_VERSION = 1

# Each migration is applied once, in order, with its row in schema_migrations; all of them in one
# transaction under the write lock (two processes opening one new database cannot both create the tables).
MIGRATIONS: tuple[tuple[int, str, str], ...] = (
    (
        1,
        "pieces with provenance",
        """
        CREATE TABLE pieces (
            id INTEGER PRIMARY KEY AUTOINCREMENT,
            scope TEXT NOT NULL,
            name TEXT NOT NULL,
            kind TEXT NOT NULL,
            value_json TEXT NOT NULL,
            taught_at TEXT NOT NULL,
            how TEXT NOT NULL,
            evidence_json TEXT NOT NULL,
            confidence REAL NOT NULL CHECK (confidence >= 0 AND confidence <= 1),
            stored_at TEXT NOT NULL
        );
        CREATE INDEX pieces_scope_name ON pieces (scope, name);
        """,
    ),
    (
        2,
        "revocation and origin",
        """
        ALTER TABLE pieces ADD COLUMN revoked_at TEXT;
        ALTER TABLE pieces ADD COLUMN revoked_reason TEXT;
        ALTER TABLE pieces ADD COLUMN origin TEXT NOT NULL DEFAULT 'taught';
        """,
    ),
)
SCHEMA_VERSION = MIGRATIONS[-1][0]


class KnowledgeStore:
    """SQLite knowledge store. ``path`` ``":memory:"`` keeps it in memory (tests, trials).

    Examples
    --------
    >>> store = KnowledgeStore(":memory:")
    >>> from visnav.teaching.procedures import Provenance
    >>> store.put("office", TaughtPiece("elevator_f1", "elevator_pose", {"pose": [1, 2, 0]},
    ...                                 Provenance("2026-01-01T00:00:00+00:00", "pointing+laser_fit")))
    1
    >>> store.get("office", "elevator_f1").value
    {'pose': [1, 2, 0]}
    """

    def __init__(self, path: str | Path = ":memory:", *, busy_timeout_s: float = 30.0) -> None:
        self.path = path
        self.busy_timeout_s = busy_timeout_s
        if str(path) != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        try:
            self._conn = sqlite3.connect(str(path), isolation_level=None)  # explicit transactions
            self._conn.execute("PRAGMA synchronous=FULL")
            self._conn.execute("PRAGMA foreign_keys=ON")
            self._migrate()
        except sqlite3.DatabaseError as exc:
            raise DataFormatError(path, f"not a knowledge store: {exc}") from None

    # ---- schema ---------------------------------------------------------------------------------------
    def _migrate(self) -> None:
        """Apply the missing migrations, all under one ``BEGIN IMMEDIATE`` write lock.

        The applied versions are read *after* taking the lock, so two processes opening one new database
        at once cannot both see it empty and both create the tables: the second waits for the first
        (``busy_timeout``), then finds every migration applied.
        """
        self._conn.execute(f"PRAGMA busy_timeout={int(self.busy_timeout_s * 1000)}")
        self._conn.execute("BEGIN IMMEDIATE")
        try:
            self._conn.execute(
                "CREATE TABLE IF NOT EXISTS schema_migrations ("
                "version INTEGER PRIMARY KEY, description TEXT NOT NULL, applied_at TEXT NOT NULL)"
            )
            done = {row[0] for row in self._conn.execute("SELECT version FROM schema_migrations")}
            newer = [v for v in done if v > SCHEMA_VERSION]
            if newer:
                raise DataFormatError(
                    self.path, f"schema version {max(newer)} is newer than this visnav's ({SCHEMA_VERSION})"
                )
            for version, description, sql in MIGRATIONS:
                if version in done:
                    continue
                for statement in (s.strip() for s in sql.split(";")):
                    if statement:
                        self._conn.execute(statement)
                self._conn.execute(
                    "INSERT INTO schema_migrations (version, description, applied_at) VALUES (?, ?, ?)",
                    (version, description, utc_now()),
                )
            self._conn.execute("COMMIT")
        except BaseException:
            self._conn.execute("ROLLBACK")
            raise

    @property
    def schema_version(self) -> int:
        row = self._conn.execute("SELECT MAX(version) FROM schema_migrations").fetchone()
        return int(row[0] or 0)

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> KnowledgeStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- pieces ---------------------------------------------------------------------------------------
    def put(self, scope: str, piece: TaughtPiece, *, origin: str = "taught") -> int:
        """Store ``piece`` as the current one of its name in ``scope`` (one committed transaction).

        A previous current piece of that name is revoked in the same transaction. Returns the row id.
        """
        value_json = json.dumps(piece.value, sort_keys=True, allow_nan=False)
        evidence_json = json.dumps(dict(piece.provenance.evidence), sort_keys=True, allow_nan=False)
        now = utc_now()
        self._conn.execute("BEGIN IMMEDIATE")
        try:
            self._conn.execute(
                "UPDATE pieces SET revoked_at = ?, revoked_reason = ? "
                "WHERE scope = ? AND name = ? AND revoked_at IS NULL",
                (now, "superseded", scope, piece.name),
            )
            cur = self._conn.execute(
                "INSERT INTO pieces (scope, name, kind, value_json, taught_at, how, evidence_json,"
                " confidence, stored_at, origin) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    scope,
                    piece.name,
                    piece.kind,
                    value_json,
                    piece.provenance.when,
                    piece.provenance.how,
                    evidence_json,
                    float(piece.provenance.confidence),
                    now,
                    origin,
                ),
            )
            self._conn.execute("COMMIT")
        except BaseException:
            self._conn.execute("ROLLBACK")
            raise
        return int(cur.lastrowid or 0)

    def revoke(self, scope: str, name: str, reason: str) -> bool:
        """Mark the current piece ``name`` as no longer believed (e.g. the button did not light)."""
        self._conn.execute("BEGIN IMMEDIATE")
        try:
            cur = self._conn.execute(
                "UPDATE pieces SET revoked_at = ?, revoked_reason = ? "
                "WHERE scope = ? AND name = ? AND revoked_at IS NULL",
                (utc_now(), reason, scope, name),
            )
            self._conn.execute("COMMIT")
        except BaseException:
            self._conn.execute("ROLLBACK")
            raise
        return cur.rowcount > 0

    def get(self, scope: str, name: str) -> TaughtPiece | None:
        """The current piece ``name`` of ``scope``, or ``None``."""
        row = self._conn.execute(
            "SELECT name, kind, value_json, taught_at, how, evidence_json, confidence FROM pieces "
            "WHERE scope = ? AND name = ? AND revoked_at IS NULL ORDER BY id DESC LIMIT 1",
            (scope, name),
        ).fetchone()
        return _row_piece(row) if row else None

    def load(self, scope: str) -> dict[str, TaughtPiece]:
        """All current pieces of ``scope`` by name."""
        rows = self._conn.execute(
            "SELECT name, kind, value_json, taught_at, how, evidence_json, confidence FROM pieces "
            "WHERE scope = ? AND revoked_at IS NULL ORDER BY id",
            (scope,),
        ).fetchall()
        return {row[0]: _row_piece(row) for row in rows}

    def history(self, scope: str, name: str | None = None) -> list[dict[str, Any]]:
        """Every row (current and revoked) of ``scope`` (and ``name``), oldest first."""
        sql = (
            "SELECT id, name, kind, taught_at, how, confidence, origin, revoked_at, revoked_reason "
            "FROM pieces WHERE scope = ?"
        )
        args: tuple[Any, ...] = (scope,)
        if name is not None:
            sql, args = sql + " AND name = ?", (scope, name)
        keys = (
            "id",
            "name",
            "kind",
            "taught_at",
            "how",
            "confidence",
            "origin",
            "revoked_at",
            "revoked_reason",
        )
        return [dict(zip(keys, row, strict=True)) for row in self._conn.execute(sql + " ORDER BY id", args)]

    def scopes(self) -> list[str]:
        return [r[0] for r in self._conn.execute("SELECT DISTINCT scope FROM pieces ORDER BY scope")]

    # ---- bundles --------------------------------------------------------------------------------------
    def export_bundle(
        self, scope: str, *, kinds: Iterable[str] | None = None, exclude_how_prefix: str = "derived"
    ) -> dict[str, Any]:
        """The current pieces of ``scope`` as a JSON-serialisable bundle (derived pieces left out)."""
        wanted = set(kinds) if kinds is not None else None
        pieces = [
            piece_to_dict(p)
            for p in self.load(scope).values()
            if (wanted is None or p.kind in wanted) and not p.provenance.how.startswith(exclude_how_prefix)
        ]
        return {
            "format": BUNDLE_FORMAT,
            "version": BUNDLE_VERSION,
            "scope": scope,
            "exported_at": utc_now(),
            "pieces": pieces,
        }

    def import_bundle(
        self, bundle: Mapping[str, Any], *, scope: str | None = None, source: str = "bundle"
    ) -> int:
        """Store every piece of ``bundle`` (one transaction each) into ``scope`` (default: the bundle's).

        Returns the number of pieces imported. Raises :class:`DataFormatError` on a malformed bundle.
        """
        pieces = check_bundle(bundle, source)
        target = scope if scope is not None else str(bundle.get("scope", "default"))
        for piece in pieces:
            self.put(target, piece, origin=f"imported:{source}")
        return len(pieces)


def _row_piece(row: tuple[Any, ...]) -> TaughtPiece:
    name, kind, value_json, when, how, evidence_json, confidence = row
    return TaughtPiece(
        name, kind, json.loads(value_json), Provenance(when, how, json.loads(evidence_json), confidence)
    )


def piece_to_dict(piece: TaughtPiece) -> dict[str, Any]:
    """A piece as plain JSON data."""
    p = piece.provenance
    return {
        "name": piece.name,
        "kind": piece.kind,
        "value": piece.value,
        "provenance": {
            "when": p.when,
            "how": p.how,
            "evidence": dict(p.evidence),
            "confidence": p.confidence,
        },
    }


def piece_from_dict(data: Mapping[str, Any], where: str = "bundle") -> TaughtPiece:
    """Inverse of :func:`piece_to_dict`; :class:`DataFormatError` naming the missing field."""
    try:
        prov = data["provenance"]
        return TaughtPiece(
            str(data["name"]),
            str(data["kind"]),
            data["value"],
            Provenance(
                str(prov["when"]), str(prov["how"]), dict(prov.get("evidence", {})), float(prov["confidence"])
            ),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise DataFormatError(where, f"piece {data.get('name', '?')!r}: missing or bad field {exc}") from None


def check_bundle(bundle: Any, source: str = "bundle") -> list[TaughtPiece]:
    """Validate a bundle's structure and return its pieces."""
    if not isinstance(bundle, Mapping) or bundle.get("format") != BUNDLE_FORMAT:
        raise DataFormatError(source, f"not a knowledge bundle (expected format {BUNDLE_FORMAT!r})")
    if int(bundle.get("version", 0)) > BUNDLE_VERSION:
        raise DataFormatError(
            source, f"bundle version {bundle.get('version')} is newer than {BUNDLE_VERSION}"
        )
    pieces = bundle.get("pieces")
    if not isinstance(pieces, list):
        raise DataFormatError(source, "pieces: must be a list")
    return [
        piece_from_dict(p if isinstance(p, Mapping) else {}, f"{source} pieces[{i}]")
        for i, p in enumerate(pieces)
    ]


def save_bundle(path: str | Path, bundle: Mapping[str, Any]) -> Path:
    """Write a bundle as JSON (atomic)."""
    return atomic_write_text(path, json.dumps(bundle, indent=2, sort_keys=True, allow_nan=False) + "\n")


def read_bundle(path: str | Path) -> dict[str, Any]:
    """Read a bundle file; :class:`DataFormatError` with the line on bad JSON."""
    path = Path(path)
    if not path.is_file():
        raise DataNotFoundError(f"{path}: no such knowledge bundle")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise DataFormatError(path, f"JSON: {exc.msg}", line=exc.lineno) from None
    check_bundle(data, str(path))
    return data
