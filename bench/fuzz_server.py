"""Long fuzzing run against a live oscillator server (the CI test runs 10^3 cases).

Run by hand: ``python bench/fuzz_server.py [--cases 100000] [--seed N]``.

The same hypothesis strategies and checks as tests/deploy/test_fuzz.py
(tests/deploy/deploy_fuzz.py): every case must get one typed reply within
the bounded wait (never INTERNAL), the server must stay alive, and at the
end it must answer ping and run a normal session bit-identical to a
pristine in-process solver. Prints the number of cases and messages, the
reply codes and states seen, and exits 1 on the first broken promise (with
hypothesis' shrunk example).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests" / "deploy"))

from deploy_fuzz import MAX_BYTES, Fuzzer, cases, normal_session  # noqa: E402
from hypothesis import HealthCheck, given, seed, settings  # noqa: E402
from railcosim.oscillator_server.solver import OscillatorSolver  # noqa: E402
from railcosim.protocol.client import SolverClient  # noqa: E402
from railcosim.protocol.codec import encode_request  # noqa: E402
from railcosim.protocol.local import LocalEndpoint  # noqa: E402
from railcosim.protocol.testing import spawn_server  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=None, help="hypothesis seed (default: random)")
    a = p.parse_args()
    argv = [sys.executable, "-m", "railcosim.oscillator_server", "--log-level", "ERROR"]
    argv += ["--max-message-bytes", str(MAX_BYTES)]
    t0 = time.perf_counter()
    with spawn_server(argv, timeout=60) as (ep, proc):
        fuzzer = Fuzzer(ep, MAX_BYTES)
        kinds: dict[str, int] = {}
        done = [0]

        @settings(
            max_examples=a.cases,
            deadline=None,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        @given(cases)
        def one_case(case):
            kinds[case.kind] = kinds.get(case.kind, 0) + 1
            fuzzer.run(case)
            if proc.poll() is not None:
                raise AssertionError(f"server died with status {proc.returncode}")
            done[0] += 1
            if done[0] % 10_000 == 0:
                print(f"  {done[0]} cases, {fuzzer.sent} messages", flush=True)

        if a.seed is not None:
            one_case = seed(a.seed)(one_case)
        one_case()
        fuzzer.ping()
        if fuzzer.state in ("CONFIGURED", "RUNNING"):
            fuzzer.exchange(encode_request(fuzzer._take_id(), "finalize"))
        fuzzer.close()
        with SolverClient(ep, "after-fuzz") as c:
            served = normal_session(c)
        alive = proc.poll() is None
    local = normal_session(LocalEndpoint(OscillatorSolver(), "pristine"))
    wall = time.perf_counter() - t0
    print(
        f"fuzz_server: {done[0]} cases, {fuzzer.sent} messages in {wall:.0f} s "
        f"({fuzzer.sent / wall:.0f} msg/s); no INTERNAL, no missing reply, server alive: {alive}"
    )
    print(f"  kinds: {kinds}")
    print(f"  reply codes (0 = ok): {dict(sorted(fuzzer.codes.items()))}")
    print(f"  states seen: {dict(fuzzer.states)}; ok ops: {dict(fuzzer.ok_ops)}")
    same = served.tobytes() == local.tobytes()
    print(f"  normal session afterwards bit-identical to a pristine solver: {same}")
    return 0 if alive and same else 1


if __name__ == "__main__":
    sys.exit(main())
