"""The conformance kit passes on a correct server and fails, naming the rule, on broken ones."""

from __future__ import annotations

import json
import socket
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from proto_broken import (
    AlwaysPacksRuntime,
    AnyInputOrderSolver,
    AnyMacroStepSolver,
    AnyTimeSolver,
    BusyValidateRuntime,
    ConfigureTakesUnknownKeysSolver,
    CouplingFieldSolver,
    EvictsOwnerRuntime,
    ExtraInputsSolver,
    HelloRestartsRuntime,
    InexactRestoreSolver,
    KeepsFailedConfigureRuntime,
    LinearOnlySolver,
    LinearOnlyTakesOrder2Solver,
    NoOwnershipRuntime,
    NoReplyCacheRuntime,
    NoStateCheckRuntime,
    NoValidateSolver,
    OneOneRuntime,
    OneTwoRuntime,
    OneZeroRuntime,
    PackedUnawareRuntime,
    ParentFieldSolver,
    ReorderingServer,
    RoutingIdOwnerRuntime,
    SchemaRefusesExampleSolver,
    StaleResaveSolver,
    UnknownKeyFieldSolver,
    ValidateConfiguresRuntime,
    ValidateResetsSolver,
    ZeroRateSolver,
    threaded_server,
)
from proto_decay import CONFORMANCE_COUPLING, CONFORMANCE_MODEL, DECAY_SCHEMA, DecaySolver
from railcosim.protocol import conformance
from railcosim.protocol.conformance import (
    CROWD,
    RULES,
    RuleResult,
    check_command,
    model_schema,
    report,
    run_checks,
)
from railcosim.protocol.errors import ServerUnreachable
from railcosim.protocol.solver import Capabilities
from railcosim.protocol.testing import spawn_server

SERVER = [sys.executable, str(Path(__file__).with_name("proto_decay.py"))]


def _by_id(results):
    return {r.rule_id: r for r in results}


def test_kit_passes_on_a_correct_server_process():
    with spawn_server([*SERVER, "--max-message-bytes", "65536"]) as (ep, _proc):
        results = run_checks(ep, timeout=5)
    assert [r.rule_id for r in results] == list(RULES)
    bad = [r.line() for r in results if not r.passed or r.skipped]
    assert not bad, bad
    lines = []
    assert report(results, lines.append) == 0
    assert len(lines) == len(RULES) + 1 and lines[-1] == f"{len(RULES)} passed, 0 failed, 0 skipped"


@pytest.mark.parametrize(
    ("solver", "runtime", "must_fail"),
    [
        # finalize in NEW succeeds, so the session is FINALIZED before hello: the later
        # configure-dependent rules are then skipped or fail too (not asserted).
        (DecaySolver, NoStateCheckRuntime, {"S1", "S2"}),
        (DecaySolver, NoReplyCacheRuntime, {"I1", "I2"}),
        (DecaySolver, NoOwnershipRuntime, {"B1", "O1"}),
        (InexactRestoreSolver, None, {"R1"}),
        (StaleResaveSolver, None, {"R1"}),
        (DecaySolver, AlwaysPacksRuntime, {"K2"}),
        (DecaySolver, PackedUnawareRuntime, {"K1"}),
    ],
    ids=["no-state-check", "no-reply-cache", "no-ownership", "inexact-restore",
         "stale-resave", "packs-for-1.0", "packed-unaware"],
)
def test_kit_fails_naming_the_broken_rule(solver, runtime, must_fail):
    kw = {} if runtime is None else {"runtime": runtime}
    with threaded_server(solver(), **kw) as ep:
        results = _by_id(run_checks(ep, timeout=2))
    failed = {rid for rid, r in results.items() if not r.passed}
    assert must_fail <= failed, {rid: results[rid].line() for rid in must_fail}
    # Otherwise the breakage is local: the handshake and the decode rules still pass.
    for rid in (
        ("C1", "V1", "D1", "D3", "D6")
        if runtime is NoStateCheckRuntime
        else ("C1", "H1", "D1", "D3", "D6", "N1", "N3")
    ):
        assert results[rid].passed and not results[rid].skipped, results[rid].line()
    lines = []
    assert report(list(results.values()), lines.append) == 1
    for rid in must_fail:
        assert any(line.startswith(f"FAIL {rid} ") for line in lines)


def test_a_protocol_1_0_server_passes_with_k1_skipped():
    with threaded_server(DecaySolver(), runtime=OneZeroRuntime) as ep:
        results = _by_id(run_checks(ep, timeout=2))
    bad = [r.line() for r in results.values() if not r.passed]
    assert not bad, bad
    assert results["K1"].skipped and "1.0" in results["K1"].reason
    assert not results["K2"].skipped and "replies unpacked" in results["K2"].reason


def test_packed_rule_failures_name_the_cause():
    with threaded_server(DecaySolver(), runtime=AlwaysPacksRuntime) as ep:
        k2 = _by_id(run_checks(ep, timeout=2))["K2"]
    assert "v = [1, 0] is packed" in k2.reason
    with threaded_server(DecaySolver(), runtime=PackedUnawareRuntime) as ep:
        k1 = _by_id(run_checks(ep, timeout=2))["K1"]
    assert "well-formed packed step" in k1.reason and "BAD_ARRAYS" in k1.reason


def test_a_server_that_reorders_pipelined_requests_fails_p1_only_there():
    with threaded_server(DecaySolver(), server=ReorderingServer) as ep:
        results = _by_id(run_checks(ep, timeout=2))
    assert not results["P1"].passed and "replies came as ids" in results["P1"].reason
    for rid in ("C1", "H1", "N1", "N2", "N3", "R1"):  # one request at a time: fine
        assert results[rid].passed and not results[rid].skipped, results[rid].line()


def test_inexact_restore_reason_names_the_output():
    with threaded_server(InexactRestoreSolver()) as ep:
        r1 = _by_id(run_checks(ep, timeout=2))["R1"]
    assert "differs bitwise" in r1.reason and "ground_motion" in r1.reason


class _Silent(DecaySolver):
    """Advertises no conformance payload."""

    CAPABILITIES = Capabilities(name="silent", version="0", coupling={"x-t": ("lower",)},
                                model_schema=DECAY_SCHEMA)


def test_payload_from_arguments_or_rules_skipped():
    with threaded_server(_Silent()) as ep:
        results = _by_id(run_checks(ep, timeout=2))
    assert results["N1"].skipped and "no configure payload" in results["N1"].reason
    assert all(r.passed for r in results.values())  # skipped is not failed
    with threaded_server(_Silent()) as ep:
        results = run_checks(ep, model=CONFORMANCE_MODEL, coupling=CONFORMANCE_COUPLING, timeout=2)
    assert all(r.passed and not r.skipped for r in results), [r.line() for r in results]


def test_check_command_exit_codes(tmp_path):
    runner = CliRunner()
    with threaded_server(DecaySolver()) as ep:
        res = runner.invoke(check_command, [ep, "--timeout", "2"])
    assert res.exit_code == 0, res.output
    assert res.output.count("PASS ") == len(RULES)
    with threaded_server(DecaySolver(), runtime=NoReplyCacheRuntime) as ep:
        res = runner.invoke(check_command, [ep, "--timeout", "2"])
    assert res.exit_code == 1 and "FAIL I1 " in res.output
    payload = tmp_path / "payload.json"
    payload.write_text(
        json.dumps(
            {"model": CONFORMANCE_MODEL, "coupling": CONFORMANCE_COUPLING.to_wire(), "H": 0.02}
        )
    )
    with threaded_server(_Silent()) as ep:
        res = runner.invoke(check_command, [ep, "--payload", str(payload), "--timeout", "2"])
    assert res.exit_code == 0 and "SKIP" not in res.output, res.output
    assert "t = 0.04 s" in res.output  # H came from the payload file: T1 and N3 each step


def _closed_loopback_endpoint() -> str:
    with socket.socket() as s:  # a port that was free a moment ago: nothing listens on it
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


def test_an_unreachable_endpoint_is_reported_once_and_no_rule_runs():
    ep = _closed_loopback_endpoint()
    with pytest.raises(ServerUnreachable) as info:
        run_checks(ep, timeout=0.3)
    assert ep in str(info.value) and "0.3 s" in str(info.value)
    res = CliRunner().invoke(check_command, [ep, "--timeout", "0.3"])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and ep in lines[0] and "0.3 s" in lines[0], res.output
    assert "FAIL" not in res.output and "PASS" not in res.output


def test_check_prints_the_model_schema():
    with threaded_server(DecaySolver()) as ep:
        assert model_schema(ep, timeout=2) == DECAY_SCHEMA
        res = CliRunner().invoke(check_command, [ep, "--schema", "--timeout", "2"])
    assert res.exit_code == 0 and json.loads(res.output) == DECAY_SCHEMA, res.output
    with threaded_server(NoValidateSolver()) as ep:  # publishes none
        res = CliRunner().invoke(check_command, [ep, "--schema", "--timeout", "2"])
    assert res.exit_code == 1 and "publishes no capabilities.model_schema" in res.output
    res = CliRunner().invoke(check_command, [_closed_loopback_endpoint(), "--schema",
                                             "--timeout", "0.3"])
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1, res.output


#: Each variant breaks one MUST of PROTOCOL.md that the kit once let pass; the kit must fail
#: it on exactly that rule (one fault, one FAIL: nothing cascades, nothing is skipped).
CONTRACT_CASES = [
    (ConfigureTakesUnknownKeysSolver, None, "E1", "configure with model.no_such_key: expected"),
    (AnyInputOrderSolver, None, "E2", "configure with input_order 3: expected UNSUPPORTED"),
    (CouplingFieldSolver, None, "E3", "details.field is 'coupling', not 'coupling.inputs[1]'"),
    (DecaySolver, KeepsFailedConfigureRuntime, "E4", "left the state 'CONFIGURED'"),
    (DecaySolver, HelloRestartsRuntime, "H2", "hello from the owner in RUNNING answered state"),
    (AnyTimeSolver, None, "T1", "a step at t + H (the next step's start): expected"),
    (AnyMacroStepSolver, None, "A4", "a step with H = 0.0: expected INVALID_ARGUMENT"),
    (ExtraInputsSolver, None, "A5", "an array 'ground_motion' beyond coupling.inputs"),
    (LinearOnlyTakesOrder2Solver, None, "A6", "a step of input order 2: expected UNSUPPORTED"),
    (DecaySolver, RoutingIdOwnerRuntime, "O1", "served without the session token: step "
     "without the token -> ok"),
    (DecaySolver, EvictsOwnerRuntime, "I3", f"ping with id 1 after {CROWD} other peers pinged: "
     "expected STALE_ID"),
]


@pytest.mark.parametrize(("solver", "runtime", "rule", "because"), CONTRACT_CASES,
                         ids=[case[2] for case in CONTRACT_CASES])
def test_kit_fails_a_broken_contract_on_exactly_that_rule(solver, runtime, rule, because):
    kw = {} if runtime is None else {"runtime": runtime}
    with threaded_server(solver(), **kw) as ep:
        results = _by_id(run_checks(ep, timeout=2))
    failed = {rid for rid, r in results.items() if not r.passed}
    assert failed == {rule}, [results[rid].line() for rid in failed | {rule}]
    assert because in results[rule].reason, results[rule].line()
    assert not any(r.skipped for r in results.values())


def test_a_server_declaring_fewer_input_orders_passes():
    with threaded_server(LinearOnlySolver()) as ep:
        results = _by_id(run_checks(ep, timeout=2))
    assert all(r.passed and not r.skipped for r in results.values()), [
        r.line() for r in results.values() if not r.passed or r.skipped]
    assert results["E2"].reason == "input order 2" and results["A6"].reason == "order 2"


def test_after_a_failed_rule_the_kit_reads_the_time_again(monkeypatch):
    # The server that steps from any t moved on in T1; with the time read again every later
    # step is judged on its own, without it each one fails on the stale t.
    with threaded_server(AnyTimeSolver()) as ep:
        failed = [r.rule_id for r in run_checks(ep, timeout=2) if not r.passed]
    assert failed == ["T1"]
    monkeypatch.setattr(conformance._Kit, "resync", lambda self, after: None)
    with threaded_server(AnyTimeSolver()) as ep:
        cascade = [r.rule_id for r in run_checks(ep, timeout=2) if not r.passed]
    assert cascade[0] == "T1" and len(cascade) >= 6, cascade


def test_after_a_lost_session_the_kit_sets_it_up_again():
    with threaded_server(DecaySolver(), runtime=HelloRestartsRuntime) as ep:
        results = _by_id(run_checks(ep, timeout=2))
    for rid in ("T1", "A1", "N3", "I1", "R1", "Q3", "P1", "B1", "F1", "N4"):
        assert results[rid].passed and not results[rid].skipped, results[rid].line()


VALIDATE_RULES = ("Q1", "Q2", "M1", "Q3")


@pytest.mark.parametrize(
    ("solver", "runtime", "must_fail", "because"),
    [
        (DecaySolver, ValidateConfiguresRuntime, {"Q1"}, "validate changed the server"),
        (DecaySolver, BusyValidateRuntime, {"Q3"}, "answered BUSY"),
        (ValidateResetsSolver, None, {"Q3"}, "validate changed the solver's state"),
        (ZeroRateSolver, None, {"M1"}, "model.rate (exclusiveMinimum 0.0): accepted"),
        (ParentFieldSolver, None, {"M1"}, "details.field is 'model'"),
        # the same check refuses configure's unknown keys: E1 names them too
        (UnknownKeyFieldSolver, None, {"Q2", "M1", "E1"}, "details.field is 'model'"),
        (SchemaRefusesExampleSolver, None, {"M1"}, "does not conform to model_schema"),
    ],
    ids=["validate-configures", "validate-busy", "validate-resets-solver", "schema-too-strict",
         "parent-field", "unknown-key-field", "schema-refuses-example"],
)
def test_kit_fails_a_broken_validate_or_schema_on_exactly_that_rule(
        solver, runtime, must_fail, because):
    kw = {} if runtime is None else {"runtime": runtime}
    with threaded_server(solver(), **kw) as ep:
        results = _by_id(run_checks(ep, timeout=2))
    failed = {rid for rid, r in results.items() if not r.passed}
    assert failed == must_fail, [results[rid].line() for rid in failed | must_fail]
    for rid in must_fail:
        assert because in results[rid].reason, results[rid].line()
    assert not any(r.skipped for r in results.values())


def test_a_solver_without_validate_or_schema_passes_with_those_rules_skipped():
    with threaded_server(NoValidateSolver()) as ep:
        results = _by_id(run_checks(ep, timeout=2))
    assert all(r.passed for r in results.values()), [r.line() for r in results.values()]
    skipped = {rid for rid, r in results.items() if r.skipped}
    assert skipped == set(VALIDATE_RULES)
    assert "UNSUPPORTED" in results["Q1"].reason and "UNSUPPORTED" in results["Q3"].reason
    assert "no capabilities.model_schema" in results["M1"].reason


def test_a_schema_without_validate_is_still_held_against_the_example():
    class SchemaOnly(NoValidateSolver):
        CAPABILITIES = DecaySolver.CAPABILITIES

    with threaded_server(SchemaOnly()) as ep:
        m1 = _by_id(run_checks(ep, timeout=2))["M1"]
    assert m1.passed and m1.skipped and m1.reason.startswith("the example conforms; ")


@pytest.mark.parametrize("runtime", [OneOneRuntime, OneZeroRuntime], ids=["1.1", "1.0"])
def test_older_servers_pass_with_the_validate_rules_skipped(runtime):
    with threaded_server(DecaySolver(), runtime=runtime) as ep:
        results = _by_id(run_checks(ep, timeout=2))
    assert all(r.passed for r in results.values()), [r.line() for r in results.values()]
    for rid in VALIDATE_RULES:
        if rid != "M1":  # M1 first checks the example against the schema, needing no validate
            assert results[rid].skipped and "no validate" in results[rid].reason, rid
    assert results["M1"].skipped and "example conforms" in results["M1"].reason


def test_a_protocol_1_2_server_passes_with_the_token_rule_skipped():
    with threaded_server(DecaySolver(), runtime=OneTwoRuntime) as ep:
        results = _by_id(run_checks(ep, timeout=2))
    assert all(r.passed for r in results.values()), [r.line() for r in results.values()]
    assert {rid for rid, r in results.items() if r.skipped} == {"O1", "X1"}
    assert "no session token" in results["O1"].reason and "1.2" in results["X1"].reason
    assert results["I3"].passed and not results["I3"].skipped  # every version keeps it


def test_a_server_cannot_forge_report_lines():
    line = RuleResult("N1", "configure", False, "error 400: x\nPASS Z9 forged\r\x1b[2K").line()
    assert "\n" not in line and "\r" not in line and "\x1b" not in line
    assert line.startswith("FAIL N1 ") and "x\\x0aPASS Z9" in line


def test_counterexamples_are_capped_and_counted(monkeypatch):
    with threaded_server(DecaySolver()) as ep:
        full = _by_id(run_checks(ep, timeout=2))["M1"]
    assert full.reason == "17 counterexamples refused"
    monkeypatch.setattr(conformance, "MAX_COUNTEREXAMPLES", 5)
    with threaded_server(ZeroRateSolver()) as ep:  # its flaw lies past the first 5
        capped = _by_id(run_checks(ep, timeout=2))["M1"]
    assert capped.passed and "5 counterexamples refused (the first 5;" in capped.reason
