"""The study's database, through SQLAlchemy Core: SQLite (the default) or PostgreSQL
(psycopg). The tool creates the schema and migrates it (a version row in
`momdp_meta`, migrations applied in order in one transaction); every step is
committed before the page or API answers."""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
import threading
import time
from collections import OrderedDict

from sqlalchemy import (Column, Float, ForeignKey, Integer, MetaData, String, Table, Text, UniqueConstraint,
                        create_engine, event, func, insert, select, update)
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError, IntegrityError, SQLAlchemyError

from ..errors import MomdpError

SCHEMA_VERSION = 3
metadata = MetaData()
meta_t = Table("momdp_meta", metadata,
               Column("key", String(64), primary_key=True),
               Column("value", Text, nullable=False))
participants = Table(
    "participants", metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("public_id", String(24), unique=True, nullable=False),   # in exports; never a credential
    Column("token_hash", String(64), unique=True, nullable=False),  # sha256 of the bearer token
    Column("condition", String(32), nullable=False),
    Column("log", String(8), nullable=False),                       # learn's label: action, verbal, state
    Column("external_id", String(64)),                              # a crowd-work platform's worker id
    Column("goal_pref", String(8)),
    Column("phase", String(16), nullable=False),
    Column("round", Integer, nullable=False),
    Column("completion_code", String(64), nullable=False),
    Column("created_at", Float, nullable=False),
    Column("finished_at", Float))
rounds = Table(
    "rounds", metadata,
    Column("participant_id", Integer, ForeignKey("participants.id"), primary_key=True),
    Column("round", Integer, primary_key=True),
    Column("outcome", String(8), nullable=False),                   # goal1, goal2, none (step limit)
    Column("steps", Integer, nullable=False),
    Column("ended_at", Float, nullable=False))
steps = Table(
    "steps", metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("participant_id", Integer, ForeignKey("participants.id"), nullable=False),
    Column("round", Integer, nullable=False),
    Column("step", Integer, nullable=False),
    Column("x", String(200), nullable=False),
    Column("action", String(16), nullable=False),
    Column("human", String(4), nullable=False),
    Column("next_x", String(200), nullable=False),
    Column("probability", Float),
    Column("belief", Text),
    Column("created_at", Float, nullable=False),
    UniqueConstraint("participant_id", "round", "step", name="one_step"))
answers = Table(
    "answers", metadata,
    Column("participant_id", Integer, ForeignKey("participants.id"), primary_key=True),
    Column("round", Integer, primary_key=True),                     # 0: the end questionnaire
    Column("item", String(32), primary_key=True),
    Column("value", Text, nullable=False),
    Column("created_at", Float, nullable=False))


def _v1(conn):
    metadata.create_all(conn, tables=[participants, rounds, steps, answers])


def _v2(conn):
    """Platform ids are looked up at every consent (nobody plays twice)."""
    from sqlalchemy import text
    conn.execute(text("CREATE INDEX IF NOT EXISTS ix_participants_external_id ON participants (external_id)"))


def _v3(conn):
    """The database itself holds "nobody plays twice": one participant per platform id,
    with case set aside (MTurk's ids are upper case, Prolific's lower; a participant who
    types an id in the other case is the same worker). The ids are ASCII (EXTERNAL), so
    SQL's lower() folds them the same way in SQLite and PostgreSQL."""
    from sqlalchemy import text
    twice = conn.execute(text("SELECT lower(external_id) FROM participants WHERE external_id IS NOT NULL "
                              "GROUP BY lower(external_id) HAVING count(*) > 1 ORDER BY 1 LIMIT 3")).scalars().all()
    if twice:
        raise MomdpError(f"participants share a platform id (case aside): {', '.join(map(repr, twice))}; "
                         "keep one participant per id (or clear external_id of the others) before upgrading")
    conn.execute(text("CREATE UNIQUE INDEX IF NOT EXISTS ux_participants_external_id "
                      "ON participants (lower(external_id))"))


# version -> migration, applied in order; a new schema version appends its own DDL here
MIGRATIONS = {1: _v1, 2: _v2, 3: _v3}


class AlreadyStarted(Exception):
    """A platform id that already has a session: between subjects, nobody plays twice."""


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def engine_url(url: str):
    """Check a --db URL; PostgreSQL goes through psycopg."""
    try:
        u = make_url(url)
    except ArgumentError:
        raise MomdpError(f"--db {url!r}: not a database URL (sqlite:///study.db or postgresql://user@host/db)") from None
    backend = u.get_backend_name()
    if backend == "sqlite":
        if not u.database or u.database == ":memory:":
            raise MomdpError("--db: give an SQLite file (sqlite:///study.db); an in-memory database loses the study")
        return u.set(drivername="sqlite+pysqlite")
    if backend in ("postgresql", "postgres"):
        return u.set(drivername="postgresql+psycopg")
    raise MomdpError(f"--db: {backend!r} databases are not supported (sqlite or postgresql)")


LOCK = ".lock"  # FILE.lock: the one server's claim on an SQLite study database
SIDECARS = ("-wal", "-shm", "-journal", LOCK)  # files SQLite (and the claim) keep beside FILE


def sqlite_files(url: str) -> tuple[list, list]:
    """(inputs, owned) of a study database for `outputs.check`: the SQLite file, and the
    files kept beside it, which an output must never replace (without them the database
    loses what it holds). Both empty for a server database."""
    f = sqlite_file(url)
    return ([f], [f + s for s in SIDECARS]) if f else ([], [])


def sqlite_file(url: str) -> str | None:
    """The file behind an SQLite URL (an input the outputs must not replace), or None."""
    u = engine_url(url)
    return u.database if u.get_backend_name() == "sqlite" else None


class Store:
    def __init__(self, url: str, create: bool = True):
        u = engine_url(url)
        self.shown = make_url(url).render_as_string(hide_password=True)  # as the user wrote it
        self.sqlite = u.get_backend_name() == "sqlite"
        if self.sqlite and not create and not os.path.isfile(u.database):
            raise MomdpError(f"--db {self.shown}: no such file")
        if self.sqlite:
            self.engine = create_engine(u, connect_args={"check_same_thread": False, "timeout": 30},
                                        pool_size=8, max_overflow=8)
            event.listen(self.engine, "connect", _sqlite_pragmas)
        else:
            self.engine = create_engine(u, pool_size=8, max_overflow=8, pool_pre_ping=True)
        self._cache_lock = threading.Lock()
        self._by_id: OrderedDict = OrderedDict()  # the participants seen last, at most `cached`
        self.cached = 20000
        self._by_hash: dict = {}
        self._insert_step = insert(steps)
        # SQLite has one writer: one lock per process keeps threads from waiting on its file lock
        self._write = threading.Lock() if self.sqlite else contextlib.nullcontext()
        # a platform id's check and its insert in one step: PostgreSQL's transactions would
        # let two requests both see no row and both insert (nobody plays twice); one server
        # owns the database (claim), so a lock in this process is enough
        self._create = threading.Lock()
        try:
            self.migrate(create)
        except SQLAlchemyError as err:
            raise MomdpError(f"--db {self.shown}: {_short(err)}") from None

    def migrate(self, create: bool = True) -> int:
        """Bring the schema to SCHEMA_VERSION; refuse a database from a newer tool."""
        with self._write, self.engine.begin() as conn:
            if create:
                metadata.create_all(conn, tables=[meta_t])
            try:
                row = conn.execute(select(meta_t.c.value).where(meta_t.c.key == "schema_version")).first()
            except SQLAlchemyError:
                raise MomdpError(f"--db {self.shown}: not a study database (no momdp_meta table)") from None
            have = int(row[0]) if row else 0
            if have > SCHEMA_VERSION:
                raise MomdpError(f"--db {self.shown}: schema version {have} is newer than this tool's "
                                 f"({SCHEMA_VERSION}); upgrade momdp-gen")
            if have == 0 and not create:
                raise MomdpError(f"--db {self.shown}: not a study database (no schema version)")
            for v in range(have + 1, SCHEMA_VERSION + 1):
                try:
                    MIGRATIONS[v](conn)
                except MomdpError as err:  # the transaction rolls back: the database stays as it was
                    raise MomdpError(f"--db {self.shown}: schema version {v}: {err}") from None
            if have == 0:
                conn.execute(insert(meta_t).values(key="schema_version", value=str(SCHEMA_VERSION)))
            elif have < SCHEMA_VERSION:
                conn.execute(update(meta_t).where(meta_t.c.key == "schema_version").values(value=str(SCHEMA_VERSION)))
            return SCHEMA_VERSION

    def claim(self) -> None:
        """Make this process the database's only server (its caches assume it): an
        exclusive lock on FILE.lock for SQLite, a session advisory lock for PostgreSQL;
        both end with the process, however it ends."""
        busy = MomdpError(f"--db {self.shown}: another `momdp-run web` is serving this database")
        if self.sqlite:
            import fcntl
            # the real file's lock: a symlink (or another relative path) to it is the same database
            self._claim = open(os.path.realpath(self.engine.url.database) + LOCK, "a")
            try:
                fcntl.flock(self._claim, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                self._claim.close()
                raise busy from None
        else:
            from sqlalchemy import text
            self._claim = self.engine.connect()
            if not self._claim.execute(text("SELECT pg_try_advisory_lock(180180)")).scalar():
                self._claim.close()
                raise busy

    def close(self):
        claim = getattr(self, "_claim", None)
        if claim is not None:
            claim.close()
        self.engine.dispose()

    # --- participants ---------------------------------------------------------
    # One server process owns a study database: it keeps the participants it has seen
    # in memory, written through on every change (the rows stay the truth on restart).
    def _cache(self, row: dict) -> dict:
        with self._cache_lock:
            self._by_id[row["id"]] = row
            self._by_hash[row["token_hash"]] = row
            while len(self._by_id) > self.cached:  # the oldest seen: read from the database again
                _, old = self._by_id.popitem(last=False)
                self._by_hash.pop(old["token_hash"], None)
        return row

    def create_participant(self, conditions: dict, external_id: str | None, code: str | None) -> tuple[str, dict]:
        """A new participant in one of the least-filled conditions (balanced, ties at random)."""
        token = secrets.token_urlsafe(24)
        rng = secrets.SystemRandom()
        with self._create, self._write, self.engine.begin() as conn:
            if external_id is not None and conn.execute(select(participants.c.id).where(
                    func.lower(participants.c.external_id) == external_id.lower())).first():
                raise AlreadyStarted(external_id)
            counts = dict(conn.execute(select(participants.c.condition, func.count())
                                       .group_by(participants.c.condition)).all())
            low = min(counts.get(c, 0) for c in conditions)
            cond = rng.choice([c for c in conditions if counts.get(c, 0) == low])
            row = {"public_id": "p" + secrets.token_hex(6), "token_hash": token_hash(token), "condition": cond,
                   "log": conditions[cond], "external_id": external_id, "goal_pref": None, "phase": "instructions",
                   "round": 1, "completion_code": code or ("C" + secrets.token_hex(5).upper()),
                   "created_at": time.time(), "finished_at": None}
            try:  # the unique index: the database's own word, whatever a lock here misses
                row["id"] = conn.execute(insert(participants).values(**row)).inserted_primary_key[0]
            except IntegrityError:
                if external_id is None:  # another constraint: not a worker who played before
                    raise
                raise AlreadyStarted(external_id) from None
        return token, dict(self._cache(row))

    def participant(self, token: str) -> dict | None:
        h = token_hash(token)
        row = self._by_hash.get(h)
        if row is None:
            with self.engine.connect() as conn:
                r = conn.execute(select(participants).where(participants.c.token_hash == h)).first()
            if r is None:
                return None
            row = self._cache(dict(r._mapping))
        return dict(row)

    def participant_by_id(self, pid: int) -> dict:
        row = self._by_id.get(pid)
        if row is None:
            with self.engine.connect() as conn:
                row = self._cache(dict(conn.execute(select(participants).where(participants.c.id == pid)).one()._mapping))
        return dict(row)

    def _changed(self, pid: int, fields: dict) -> None:
        with self._cache_lock:
            row = self._by_id.get(pid)
            if row is not None:
                row.update(fields)

    def set_participant(self, pid: int, **fields) -> None:
        with self._write, self.engine.begin() as conn:
            conn.execute(update(participants).where(participants.c.id == pid).values(**fields))
        self._changed(pid, fields)

    # --- steps ----------------------------------------------------------------
    def steps(self, pid: int, rnd: int | None = None) -> list[dict]:
        q = select(steps).where(steps.c.participant_id == pid)
        if rnd is not None:
            q = q.where(steps.c.round == rnd)
        with self.engine.connect() as conn:
            return [dict(r._mapping) for r in conn.execute(q.order_by(steps.c.round, steps.c.step))]

    def outcomes(self, pid: int) -> dict[int, str]:
        with self.engine.connect() as conn:
            return dict(conn.execute(select(rounds.c.round, rounds.c.outcome).where(rounds.c.participant_id == pid)).all())

    def add_step(self, pid: int, rnd: int, rec: dict, after: dict | None) -> bool:
        """Commit one step (and, when it ends the round, the round and the next phase).
        False when that step is already recorded (a retried request)."""
        now = time.time()
        row = {"participant_id": pid, "round": rnd, "step": rec["step"], "x": rec["x"], "action": rec["action"],
               "human": rec["human"], "next_x": rec["next_x"], "probability": rec["probability"],
               "belief": json.dumps(rec["belief"]) if rec["belief"] is not None else None, "created_at": now}
        try:
            with self._write, self.engine.begin() as conn:
                conn.execute(self._insert_step, row)
                if rec["outcome"] is not None:
                    conn.execute(insert(rounds).values(participant_id=pid, round=rnd, outcome=rec["outcome"],
                                                       steps=rec["step"], ended_at=now))
                    conn.execute(update(participants).where(participants.c.id == pid).values(**after))
        except IntegrityError:
            return False
        if rec["outcome"] is not None:
            self._changed(pid, after)
        return True

    def end_round(self, pid: int, rnd: int, outcome: str, n_steps: int, after: dict) -> bool:
        """Record a round's end without a step (a replay found it over by the study's
        present step limit). False when it is already recorded (another request did)."""
        try:
            with self._write, self.engine.begin() as conn:
                conn.execute(insert(rounds).values(participant_id=pid, round=rnd, outcome=outcome,
                                                   steps=n_steps, ended_at=time.time()))
                conn.execute(update(participants).where(participants.c.id == pid).values(**after))
        except IntegrityError:
            return False
        self._changed(pid, after)
        return True

    def add_answers(self, pid: int, rnd: int, values: dict, fields: dict) -> None:
        now = time.time()
        with self._write, self.engine.begin() as conn:
            for item, value in values.items():
                conn.execute(insert(answers).values(participant_id=pid, round=rnd, item=item, value=value,
                                                    created_at=now))
            conn.execute(update(participants).where(participants.c.id == pid).values(**fields))
        self._changed(pid, fields)

    def set_meta(self, key: str, value: str) -> None:
        with self._write, self.engine.begin() as conn:
            if conn.execute(select(meta_t.c.key).where(meta_t.c.key == key)).first():
                conn.execute(update(meta_t).where(meta_t.c.key == key).values(value=value))
            else:
                conn.execute(insert(meta_t).values(key=key, value=value))

    def meta(self, key: str) -> str | None:
        with self.engine.connect() as conn:
            row = conn.execute(select(meta_t.c.value).where(meta_t.c.key == key)).first()
        return row[0] if row else None

    # --- export ---------------------------------------------------------------
    def all(self, table: Table, order) -> list[dict]:
        with self.engine.connect() as conn:
            return [dict(r._mapping) for r in conn.execute(select(table).order_by(*order))]

    def answered(self, item: str) -> bool:
        """Whether any participant has answered the question `item`."""
        with self.engine.connect() as conn:
            return conn.execute(select(answers.c.item).where(answers.c.item == item).limit(1)).first() is not None

    def recent_texts(self, items: list[str], limit: int = 20) -> list[dict]:
        """The latest free-text answers (shown escaped on the admin page)."""
        if not items:
            return []
        q = (select(participants.c.public_id, participants.c.condition, answers.c.item, answers.c.value)
             .join(participants, participants.c.id == answers.c.participant_id)
             .where(answers.c.item.in_(items)).order_by(answers.c.created_at.desc()).limit(limit))
        with self.engine.connect() as conn:
            return [dict(r._mapping) for r in conn.execute(q)]

    def counts(self) -> dict:
        with self.engine.connect() as conn:
            rows = conn.execute(select(participants.c.condition, participants.c.phase, func.count())
                                .group_by(participants.c.condition, participants.c.phase)).all()
            n_steps = conn.execute(select(func.count()).select_from(steps)).scalar_one()
        out: dict = {}
        for cond, phase, n in rows:
            out.setdefault(cond, {})[phase] = n
        return {"conditions": out, "steps": n_steps}


def _sqlite_pragmas(dbapi_conn, _record):
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")   # readers do not block the writer
    cur.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: a killed process loses no committed step
    cur.execute("PRAGMA foreign_keys=ON")
    cur.close()


def _short(err: Exception) -> str:
    """The database's message without SQL or parameters (never shown to participants)."""
    orig = getattr(err, "orig", None)
    text = str(orig if orig is not None else err).strip().splitlines()
    return text[0] if text else type(err).__name__
