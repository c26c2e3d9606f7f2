"""Simulated participants over loopback (the bench and the tests): each plays a
whole session through the JSON API on its own keep-alive connection; asyncio
keeps hundreds at once cheap. Bounded in count and time; returns per-request
latencies and what the server acknowledged, to check against the database."""
from __future__ import annotations

import asyncio
import json
import random
import time
from dataclasses import dataclass, field


@dataclass
class Result:
    participants: int = 0
    finished: int = 0
    step_latency: list = field(default_factory=list)
    requests: int = 0
    errors: list = field(default_factory=list)
    acked: dict = field(default_factory=dict)   # token -> {round: steps acknowledged}
    elapsed: float = 0.0


class Conn:
    def __init__(self, host: str, port: int):
        self.host, self.port = host, port
        self.reader = self.writer = None

    async def open(self):
        self.reader, self.writer = await asyncio.open_connection(self.host, self.port)

    async def call(self, method: str, path: str, body=None, token: str | None = None) -> tuple[int, dict]:
        data = json.dumps(body).encode() if body is not None else b""
        head = [f"{method} {path} HTTP/1.1", f"Host: {self.host}:{self.port}", "Connection: keep-alive",
                f"Content-Length: {len(data)}"]
        if body is not None:
            head.append("Content-Type: application/json")
        if token:
            head.append(f"Authorization: Bearer {token}")
        self.writer.write(("\r\n".join(head) + "\r\n\r\n").encode() + data)
        await self.writer.drain()
        status_line = await self.reader.readline()
        if not status_line:
            raise ConnectionError("the server closed the connection")
        status = int(status_line.split()[1])
        length, close = 0, False
        while True:
            line = await self.reader.readline()
            if line in (b"\r\n", b"\n", b""):
                break
            k, _, v = line.decode("latin-1").partition(":")
            if k.strip().lower() == "content-length":
                length = int(v.strip())
            elif k.strip().lower() == "connection" and v.strip().lower() == "close":
                close = True
        payload = await self.reader.readexactly(length) if length else b""
        if close:
            self.close()
            await self.open()
        return status, (json.loads(payload) if payload else {})

    def close(self):
        if self.writer is not None:
            self.writer.close()


async def participant(host, port, res: Result, rng: random.Random, think: float, deadline: float):
    conn = Conn(host, port)
    await conn.open()
    res.participants += 1
    try:
        st, v = await conn.call("POST", "/api/v1/session", {"consent": True})
        res.requests += 1
        if st != 201:
            res.errors.append(f"session: {st}")
            return
        tok = v["token"]
        res.acked[tok] = {}
        st, v = await conn.call("POST", "/api/v1/goal", {"goal": rng.choice(["goal1", "goal2"])}, tok)
        res.requests += 1
        alpha = rng.random()  # how readily this participant follows the robot
        last_robot = None
        while v.get("phase") != "done" and time.monotonic() < deadline:
            if think:
                await asyncio.sleep(rng.uniform(0.5, 1.5) * think)
            if v["phase"] == "play":
                if last_robot and rng.random() < alpha:
                    move = last_robot
                else:
                    move = "ccw" if rng.random() < 0.7 else "cw"
                t0 = time.perf_counter()
                st, v2 = await conn.call("POST", "/api/v1/step",
                                         {"round": v["round"], "step": v["next_step"], "move": move}, tok)
                res.step_latency.append(time.perf_counter() - t0)
                res.requests += 1
                if st != 200:
                    res.errors.append(f"step: {st} {v2.get('error')}")
                    return
                acked = res.acked[tok]
                acked[v["round"]] = acked.get(v["round"], 0) + 1
                a = v2["played"]["action"]
                last_robot = {"rotate_cw": "cw", "say_cw": "cw", "rotate_ccw": "ccw", "say_ccw": "ccw"}.get(a)
                v = v2
            elif v["phase"] in ("questions", "final"):
                ans = {q["id"]: rng.randint(1, q["scale"]) if q["kind"] == "likert" else "fine"
                       for q in v["questions"] if q["kind"] != "choice"}
                st, v = await conn.call("POST", "/api/v1/answers",
                                        {"round": v["round"] if v["phase"] == "questions" else 0, "answers": ans}, tok)
                res.requests += 1
                if st != 200:
                    res.errors.append(f"answers: {st} {v.get('error')}")
                    return
            else:
                res.errors.append(f"unexpected phase {v.get('phase')}")
                return
        if v.get("phase") == "done":
            res.finished += 1
    except (OSError, ConnectionError, asyncio.IncompleteReadError, ValueError) as err:
        res.errors.append(f"{type(err).__name__}: {err}")
    finally:
        conn.close()


def run(host: str, port: int, n: int = 200, think: float = 0.5, seconds: float = 60.0, seed: int = 0,
        ramp: float = 1.0) -> Result:
    """n participants at once (started over `ramp` seconds), each until done or the deadline."""
    res = Result()
    master = random.Random(seed)

    async def main():
        deadline = time.monotonic() + seconds
        tasks = []
        for i in range(n):
            tasks.append(asyncio.create_task(
                participant(host, port, res, random.Random(master.random()), think, deadline)))
            if ramp:
                await asyncio.sleep(ramp / n)
        await asyncio.wait_for(asyncio.gather(*tasks), timeout=seconds + 30)

    t0 = time.perf_counter()
    asyncio.run(main())
    res.elapsed = time.perf_counter() - t0
    return res


def percentile(values, q: float) -> float:
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q / 100 * (len(v) - 1))))]


def check_against_db(store, res: Result) -> list[str]:
    """Every acknowledged step is in the database once, numbered 1..n per round."""
    from .db import token_hash
    problems = []
    for tok, rounds in res.acked.items():
        p = store.participant(tok)
        if p is None:
            problems.append(f"participant {token_hash(tok)[:8]} missing")
            continue
        have: dict = {}
        for s in store.steps(p["id"]):
            have.setdefault(s["round"], []).append(s["step"])
        for r in set(rounds) | set(have):
            got = have.get(r, [])
            if got != list(range(1, len(got) + 1)):
                problems.append(f"{p['public_id']} round {r}: steps {got[:5]}... not 1..n once each")
            if len(got) != rounds.get(r, 0):
                problems.append(f"{p['public_id']} round {r}: {len(got)} in the database, "
                                f"{rounds.get(r, 0)} acknowledged")
    return problems


def start_server(conditions, db_url: str, *extra, timeout: float = 60.0):
    """`momdp-run web` in a child process on a free loopback port: (process, port).
    Its stderr goes to a file (a pipe nobody reads would fill and stall the server)."""
    import os
    import re
    import subprocess
    import sys
    import tempfile
    cmd = [sys.executable, "-m", "momdp_gen.cli.run", "web", str(conditions), "--db", db_url, "--port", "0",
           "--admin-secret", "bench-secret-123", "--sessions-per-client", "0", *extra]  # all from loopback
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    err = tempfile.TemporaryFile(mode="w+")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, env=env, cwd=root)
    proc.stderr_file = err
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        line = proc.stdout.readline()
        if not line:
            break
        m = re.search(r"listening on http://[^:]+:(\d+)/", line)
        if m:
            return proc, int(m.group(1))
    proc.kill()
    proc.wait()
    err.seek(0)
    raise RuntimeError(f"the server did not start: {err.read().strip()[-400:]}")
