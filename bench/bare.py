"""The baseline of `bench swarm` and `bench bus`: the swarm's exchange with nothing around it, on raw zenoh-python.

    python -m voltswarm.bench.bare plant --agents 4 --steps 4000 --comm-every 10 --port P   (the bench runs it)

A plant process and N agent processes, each a bare zenoh-python session with the same transport
settings as voltswarm's bus (peer mode on 127.0.0.1, gossip, the same runtime threads) and blocking
FIFO receives, the fastest receive path (`voltswarm.runtime.bus`). With --period-s P it runs in real time
(`_paced`: the plant on the wall clock, answers due before the next step, agents waiting for nothing but
the measurement), the baseline of `bench realtime`. Step k in lockstep: the plant publishes one measurement
message for all agents (N × 3 floats and the pilot voltage, msgpack); every agent, at a communication
step (k a multiple of comm_every), sends its state to its two ring neighbours and waits for theirs,
then answers with a set point; the plant waits for every answer. No controller, no plant model, no
validation, no telemetry: what is left is the messages, so the swarm's steps per second over these
are the price of everything voltswarm does on top. The plant prints one JSON line:
{"steps_per_s": ..., "agents": N, "steps": ..., "agent_cpu_us_per_step": ..., "agent_cpu_us_per_step_each": [...],
"plant_cpu_us_per_step": ..., "cpu_cores": ...}, the agents' CPU being their process's (`time.process_time`, Zenoh's
threads included) from their first measurement to the plant's stop, over the plant's steps; cpu_cores: every
process's CPU together over the wall time of the steps.

--agent-loop: how an agent waits for its messages, to price an asyncio agent against today's thread on
the same exchange. `thread` (default): blocking FIFO receives, as voltswarm's agents do. `asyncio`: the
step loop is a coroutine; a callback in Zenoh's network thread (`Callback(indirect=False)`) appends each
payload to a deque and wakes the event loop only when it waits. `asyncio-queue`: the callback hands every
message to an `asyncio.Queue` (`call_soon_threadsafe`). docs/concepts/decisions.md has what they cost.

`echo`: the other end of `Pinger`: a round trip between two processes (publish, the other answers at
once), and a one-way flood it counts; the raw counterpart of voltswarm's bus in `bench bus`.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import threading
import time
from collections import deque
from typing import Any

import msgpack
import zenoh

from voltswarm.runtime import rtsched
from voltswarm.runtime.bus import RUNTIME, BusConfig
from voltswarm.runtime.clock import DeadlineTimer, Pacer, precise_sleeps

READY_TIMEOUT_S = 60.0
AGENT_LOOPS = ("thread", "asyncio", "asyncio-queue")


def _session(listen: str, connect: str | None, period_s: float = 0.0) -> zenoh.Session:
    """A session with voltswarm's transport settings: lockstep's, or real time's if period_s > 0."""
    os.environ.setdefault("ZENOH_RUNTIME", RUNTIME)
    cfg = BusConfig(listen=(listen,), connect=(connect,) if connect else (), lockstep=period_s <= 0)
    return zenoh.open(cfg.zenoh_config())


def _publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE, express=True)


def _wait_matched(pubs: list[zenoh.Publisher]) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not all(getattr(p.matching_status, "matching", False) for p in pubs):
        if time.monotonic() > deadline:
            raise SystemExit("bare exchange: peers did not connect within 60 s")
        time.sleep(0.005)


def plant(n: int, steps: int, comm_every: int, port: int, period_s: float = 0.0, priority: int | None = None,
          agent_loop: str = "thread") -> dict[str, Any]:
    """Lockstep (period_s = 0: each step as soon as every answer of the last is in) or real time; `priority`: this
    process at SCHED_FIFO priority + 1 and the agents at priority, as the swarm's (None: normal); `agent_loop`:
    the agents' receive style (AGENT_LOOPS, see the module docstring)."""
    if priority is not None:
        rtsched.apply(priority + 1)
    root = f"bare/{os.getpid()}"
    s = _session(f"tcp/127.0.0.1:{port}", None, period_s)
    box = s.declare_subscriber(f"{root}/plant/**", zenoh.handlers.FifoChannel(1 << 16))
    meas = _publisher(s, f"{root}/meas")
    kids = [subprocess.Popen([sys.executable, "-m", "voltswarm.bench.bare", "agent", "--id", str(i), "--agents", str(n),
                              "--comm-every", str(comm_every), "--port", str(port), "--root", root,
                              "--period-s", repr(period_s), "--agent-loop", agent_loop,
                              *(["--rt-priority", str(priority)] if priority else [])], stdout=subprocess.PIPE)
            for i in range(n)]
    try:
        _wait_matched([meas])
        ready: set[bytes] = set()
        while len(ready) < n:  # every agent's publishers are matched: it says so once
            ready.add(bytes(box.recv().payload.to_bytes()))
        t0, cpu0 = time.perf_counter(), time.process_time()
        if period_s > 0:
            out: dict[str, Any] = _paced(s, box, meas, root, n, steps, period_s)
            own = time.process_time() - cpu0, time.perf_counter() - t0
            meas.put(msgpack.packb([-1]))
            return {**out, **_cpu(kids, steps, 30, *own), "agent_loop": agent_loop}
        for k in range(steps):
            meas.put(msgpack.packb([k, [1e5] * n, [2e4] * n, [2e4] * n, 1.0]))
            for _ in range(n):
                msgpack.unpackb(box.recv().payload.to_bytes())
        own = time.process_time() - cpu0, time.perf_counter() - t0
        rate = steps / own[1]
        meas.put(msgpack.packb([-1]))
        cpu = _cpu(kids, steps, 10, *own)
    finally:
        for kid in kids:
            if kid.poll() is None:
                kid.kill()
                kid.wait()
        s.close()  # type: ignore[no-untyped-call]
    return {"steps_per_s": rate, "agents": n, "steps": steps, **cpu, "agent_loop": agent_loop}


def _cpu(kids: list[subprocess.Popen[bytes]], steps: int, timeout_s: float, plant_cpu_s: float, wall_s: float
         ) -> dict[str, Any]:
    """Wait for the agents to exit; their CPU per plant step in µs (each agent prints its CPU time as its last line),
    the plant's, and every process's together over the wall time of the steps, in cores."""
    each = []
    for kid in kids:
        out, _ = kid.communicate(timeout=timeout_s)
        each.append(json.loads(out.decode().strip().splitlines()[-1])["cpu_s"] * 1e6 / steps)
    total_s = (sum(each) * steps / 1e6 + plant_cpu_s)
    return {"agent_cpu_us_per_step": sum(each) / len(each), "agent_cpu_us_per_step_each": each,
            "plant_cpu_us_per_step": plant_cpu_s * 1e6 / steps, "cpu_cores": total_s / wall_s if wall_s > 0 else 0.0}


def _paced(s: zenoh.Session, box: Any, meas: zenoh.Publisher, root: str, n: int, steps: int,
           period_s: float) -> dict[str, float]:
    """The plant in real time: step k's message at t0 + k·period, its answers due before the next step begins
    (a deadline timer as voltswarm's plant server has; answers for a step already over are dropped)."""
    pacer = Pacer(period_s)
    at, waits = [0], [-1]

    def fire(k: int) -> None:
        s.put(f"{root}/plant/deadline", str(k), allowed_destination=zenoh.Locality.SESSION_LOCAL)

    precise_sleeps()
    timer = DeadlineTimer(pacer, lambda: at[0], lambda k: waits[0] == k, fire)
    latencies: list[int] = []
    misses = 0
    try:
        for k in range(steps):
            at[0] = k
            pacer.wait_start(k)
            meas.put(msgpack.packb([k, [1e5] * n, [2e4] * n, [2e4] * n, 1.0, time.time_ns()]))
            have, waits[0] = 0, k
            passed = time.monotonic() >= pacer.deadline(k)
            while have < n and not passed:
                sample = box.recv()
                raw = sample.payload.to_bytes()
                if str(sample.key_expr).endswith("/deadline"):
                    passed = int(raw) >= k
                    continue
                m = msgpack.unpackb(raw)
                if m[1] == k:
                    have += 1
                    latencies.append(time.time_ns() - m[4])
            waits[0] = -1
            misses += n - have
    finally:
        timer.stop()
    latencies.sort()

    def quantile_us(f: float) -> float:
        return latencies[min(len(latencies) - 1, int(f * len(latencies)))] / 1e3 if latencies else 0.0

    return {"miss_pct": 100.0 * misses / (steps * n), "sp_p50_us": quantile_us(0.5), "sp_p99_us": quantile_us(0.99),
            "agents": n, "steps": steps}


def agent(i: int, n: int, comm_every: int, port: int, root: str, period_s: float = 0.0,
          agent_loop: str = "thread") -> None:
    """One agent (see the module docstring); at the end it prints {"cpu_s": ...}: its CPU from its first measurement."""
    if agent_loop == "thread":
        cpu = _agent_thread(i, n, comm_every, port, root, period_s)
    else:
        coro = _agent_async(i, n, comm_every, port, root, period_s, agent_loop == "asyncio-queue")
        cpu = asyncio.run(coro)
    print(json.dumps({"cpu_s": cpu}), flush=True)


def _agent_thread(i: int, n: int, comm_every: int, port: int, root: str, period_s: float) -> float:
    s = _session("tcp/127.0.0.1:0", f"tcp/127.0.0.1:{port}", period_s)
    clock = s.declare_subscriber(f"{root}/meas", zenoh.handlers.FifoChannel(1 << 16))
    states = s.declare_subscriber(f"{root}/agent/{i}/**", zenoh.handlers.FifoChannel(1 << 16))
    sp = _publisher(s, f"{root}/plant/sp/{i}")
    ring = sorted({(i - 1) % n, (i + 1) % n} - {i})
    out = [_publisher(s, f"{root}/agent/{j}/state/{i}") for j in ring]
    _wait_matched([sp, *out])
    sp.put(str(i).encode())
    paced = period_s > 0
    cpu0 = None
    while True:
        m = msgpack.unpackb(clock.recv().payload.to_bytes())
        if cpu0 is None:
            cpu0 = time.process_time()
        while paced and m[0] >= 0 and (newer := clock.try_recv()) is not None:  # behind: the newest one
            m = msgpack.unpackb(newer.payload.to_bytes())
        k = m[0]
        if k < 0:
            break
        if k == 0:  # later states go out right after the set point before them, as voltswarm's agents do
            _send_state(i, k, out)
        if paced:  # real time: what has come, without waiting
            while (st := states.try_recv()) is not None:
                msgpack.unpackb(st.payload.to_bytes())
        elif k % comm_every == 0:
            for _ in ring:
                msgpack.unpackb(states.recv().payload.to_bytes())
        _answer(i, k, m, comm_every, sp, out)
    cpu = time.process_time() - (cpu0 or 0.0)
    s.close()  # type: ignore[no-untyped-call]
    return cpu


def _send_state(i: int, k: int, out: list[zenoh.Publisher]) -> None:
    data = msgpack.packb([i, k, 0.1, 0.0, time.time_ns()])
    for p in out:
        p.put(data)


def _answer(i: int, k: int, m: list[Any], comm_every: int, sp: zenoh.Publisher, out: list[zenoh.Publisher]) -> None:
    """Step k's set point, then x(k+1) to the neighbours if k + 1 is a communication step."""
    sp.put(msgpack.packb([i, k, m[3][i], False, time.time_ns()]))
    if (k + 1) % comm_every == 0:
        _send_state(i, k + 1, out)


class _Wakeup:
    """A subscription's payloads for a coroutine: Zenoh's network thread appends each to a deque and wakes the event
    loop only if the coroutine is waiting (`queue`: hands every payload to an asyncio.Queue instead)."""

    def __init__(self, loop: asyncio.AbstractEventLoop, queue: bool) -> None:
        self.loop, self.items, self.lock = loop, deque[bytes](), threading.Lock()
        self.waiter: asyncio.Future[None] | None = None
        self.queue: asyncio.Queue[bytes] | None = asyncio.Queue() if queue else None

    def __call__(self, sample: zenoh.Sample) -> None:  # Zenoh's network thread
        data = bytes(sample.payload.to_bytes())
        if self.queue is not None:
            self.loop.call_soon_threadsafe(self.queue.put_nowait, data)
            return
        with self.lock:
            self.items.append(data)
            waiter, self.waiter = self.waiter, None
        if waiter is not None:
            self.loop.call_soon_threadsafe(_wake, waiter)

    async def get(self) -> bytes:
        if self.queue is not None:
            return await self.queue.get()
        while True:
            with self.lock:
                if self.items:
                    return self.items.popleft()
                waiter = self.waiter = self.loop.create_future()
            await waiter

    def try_get(self) -> bytes | None:
        if self.queue is not None:
            return None if self.queue.empty() else self.queue.get_nowait()
        with self.lock:
            return self.items.popleft() if self.items else None


def _wake(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_result(None)


async def _agent_async(i: int, n: int, comm_every: int, port: int, root: str, period_s: float, queue: bool) -> float:
    """The thread's loop as a coroutine, each receive awaited (see `_Wakeup`)."""
    loop = asyncio.get_running_loop()
    s = _session("tcp/127.0.0.1:0", f"tcp/127.0.0.1:{port}", period_s)
    clock, states = _Wakeup(loop, queue), _Wakeup(loop, queue)
    subs = [s.declare_subscriber(f"{root}/meas", zenoh.handlers.Callback(clock, indirect=False)),
            s.declare_subscriber(f"{root}/agent/{i}/**", zenoh.handlers.Callback(states, indirect=False))]
    sp = _publisher(s, f"{root}/plant/sp/{i}")
    ring = sorted({(i - 1) % n, (i + 1) % n} - {i})
    out = [_publisher(s, f"{root}/agent/{j}/state/{i}") for j in ring]
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not all(getattr(p.matching_status, "matching", False) for p in [sp, *out]):
        if time.monotonic() > deadline:
            raise SystemExit("bare exchange: peers did not connect within 60 s")
        await asyncio.sleep(0.005)
    sp.put(str(i).encode())
    paced = period_s > 0
    cpu0 = None
    while True:
        m = msgpack.unpackb(await clock.get())
        if cpu0 is None:
            cpu0 = time.process_time()
        while paced and m[0] >= 0 and (newer := clock.try_get()) is not None:  # behind: the newest one
            m = msgpack.unpackb(newer)
        k = m[0]
        if k < 0:
            break
        if k == 0:
            _send_state(i, k, out)
        if paced:
            while (st := states.try_get()) is not None:
                msgpack.unpackb(st)
        elif k % comm_every == 0:
            for _ in ring:
                msgpack.unpackb(await states.get())
        _answer(i, k, m, comm_every, sp, out)
    cpu = time.process_time() - (cpu0 or 0.0)
    del subs
    s.close()  # type: ignore[no-untyped-call]
    return cpu


def echo(port: int, root: str) -> None:
    """Answer every message on <root>/ping with the same bytes on <root>/pong, until b"stop"."""
    s = _session("tcp/127.0.0.1:0", f"tcp/127.0.0.1:{port}")
    box = s.declare_subscriber(f"{root}/ping", zenoh.handlers.FifoChannel(1 << 16))
    pong = _publisher(s, f"{root}/pong")
    _wait_matched([pong])
    pong.put(b"ready")
    counting, count = False, 0
    while True:
        raw = box.recv().payload.to_bytes()
        if raw == b"stop":
            break
        if raw == b"flood":  # count what follows, without answering, until b"done"
            counting, count = True, 0
        elif raw == b"done":
            counting = False
            pong.put(msgpack.packb(count))
        else:
            msgpack.unpackb(raw)
            if counting:
                count += 1
            else:
                pong.put(raw)
    s.close()  # type: ignore[no-untyped-call]


class Pinger:
    """The measuring end of a raw round trip (its echo runs in a child process). Close it."""

    def __init__(self, port: int) -> None:
        self.root = f"bare/{os.getpid()}/rt"
        self.s = _session(f"tcp/127.0.0.1:{port}", None)
        self.box = self.s.declare_subscriber(f"{self.root}/pong", zenoh.handlers.FifoChannel(1 << 16))
        self.ping = _publisher(self.s, f"{self.root}/ping")
        self.kid = subprocess.Popen([sys.executable, "-m", "voltswarm.bench.bare", "echo", "--port", str(port),
                                     "--root", self.root])
        _wait_matched([self.ping])
        self.box.recv()  # the echo's publisher is matched too

    def round_trips(self, payload: bytes, n: int) -> list[float]:
        """n round trips of payload, in µs each."""
        out = []
        for _ in range(n):
            t = time.perf_counter()
            self.ping.put(payload)
            msgpack.unpackb(self.box.recv().payload.to_bytes())
            out.append((time.perf_counter() - t) * 1e6)
        return out

    def throughput(self, payload: bytes, n: int) -> float:
        """Messages per second: n messages of payload one way, until the echo has counted them all."""
        self.ping.put(b"flood")
        t = time.perf_counter()
        for _ in range(n):
            self.ping.put(payload)
        self.ping.put(b"done")
        got = msgpack.unpackb(self.box.recv().payload.to_bytes())
        rate = n / (time.perf_counter() - t)
        if got != n:
            raise RuntimeError(f"bare throughput: {got} of {n} messages arrived")
        return rate

    def close(self) -> None:
        self.ping.put(b"stop")
        try:
            self.kid.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.kid.kill()
            self.kid.wait()
        self.s.close()  # type: ignore[no-untyped-call]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m voltswarm.bench.bare", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("role", choices=("plant", "agent", "echo"))
    p.add_argument("--agents", type=int, default=4)
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--comm-every", type=int, default=10)
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--id", type=int, default=0)
    p.add_argument("--root", default="")
    p.add_argument("--period-s", type=float, default=0.0, help="real time at this control period (0: lockstep)")
    p.add_argument("--rt-priority", type=int, default=None, help="SCHED_FIFO: the agents at N, the plant at N + 1")
    p.add_argument("--agent-loop", choices=AGENT_LOOPS, default="thread",
                   help="how the agents wait for their messages (default thread; see above)")
    a = p.parse_args(argv)
    if a.role == "plant":
        print(json.dumps(plant(a.agents, a.steps, a.comm_every, a.port, a.period_s, a.rt_priority, a.agent_loop)))
    elif a.role == "agent":
        if a.rt_priority is not None:
            rtsched.apply(a.rt_priority)
        agent(a.id, a.agents, a.comm_every, a.port, a.root, a.period_s, a.agent_loop)
    else:
        echo(a.port, a.root)
    return 0


if __name__ == "__main__":
    sys.exit(main())
