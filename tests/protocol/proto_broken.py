"""Deliberately broken servers: each breaks one protocol rule the kit must catch.

Every one is the correct runtime or solver with one rule removed, so the
failure the kit reports can only come from that rule.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
from collections.abc import Iterator, Mapping
from typing import Any

import msgpack
from proto_decay import CONFORMANCE_COUPLING, DECAY_SCHEMA, DecayModel, DecaySolver
from railcosim.protocol import schema
from railcosim.protocol.codec import Limits, Request
from railcosim.protocol.errors import InvalidArgument
from railcosim.protocol.runtime import Outcome, SolverRuntime, State, _PeerRecord, _Session
from railcosim.protocol.server import SolverServer
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import ConfigureResult, CouplingSpec, Solver, StepResult


class NoStateCheckRuntime(SolverRuntime):
    """Leaves the state machine to the solver (which only knows 'configured/running')."""

    def _check_state(self, op: str) -> None:
        return None


class NoReplyCacheRuntime(SolverRuntime):
    """Runs every request, repeated ids included (a retried step would step twice)."""

    def _cached(self, req: Request, peer: bytes) -> Outcome | None:
        return None


class NoOwnershipRuntime(SolverRuntime):
    """Lets any peer take over a running session."""

    def _check_owner(self, req: Request, peer: bytes) -> None:
        return None


class RoutingIdOwnerRuntime(SolverRuntime):
    """Issues session tokens, but takes every request from the owner's routing id for the
    owner's, token or not (the 1.2 rule: whoever connects with that id has the session)."""

    def _check_owner(self, req: Request, peer: bytes) -> None:
        if peer == self._session.owner:
            req = req._replace(session=self._session.token)
        super()._check_owner(req, peer)


class EvictsOwnerRuntime(SolverRuntime):
    """Forgets the least recent peer when its table is full, the session owner's too: a crowd
    of pings lets the owner's retried step run again and its stale ids run at all."""

    def _remember(self, peer: bytes, request_id: int, frames: list[Any]) -> None:
        self._peers[peer] = _PeerRecord(request_id, frames)
        self._peers.move_to_end(peer)
        while len(self._peers) > self.max_peers:
            self._peers.popitem(last=False)


class AlwaysPacksRuntime(SolverRuntime):
    """Packs reply arrays whatever the client speaks (a 1.0 client cannot read them)."""

    @staticmethod
    def _may_pack(req: Request) -> bool:
        return True


class PackedUnawareRuntime(SolverRuntime):
    """Says 1.1 in hello but decodes as 1.0 would: the header key ``packed`` is ignored."""

    def handle(self, frames: Any, peer: bytes) -> Outcome:
        frames = list(frames)
        with contextlib.suppress(Exception):  # undecodable headers: left to the runtime
            header = msgpack.unpackb(bytes(memoryview(frames[1])))
            if isinstance(header, dict) and "packed" in header:
                del header["packed"]
                frames[1] = msgpack.packb(header)
        return super().handle(frames, peer)


class OneZeroRuntime(SolverRuntime):
    """Not broken: a server of protocol 1.0 (negotiates 1.0, never packs)."""

    @staticmethod
    def _may_pack(req: Request) -> bool:
        return False

    def _op_hello(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        result, arrays = super()._op_hello(req, peer)
        return {**result, "protocol": [1, 0]}, arrays


class ValidateConfiguresRuntime(SolverRuntime):
    """Takes a validate in GREETED for a configure: the server moves to CONFIGURED and the
    validating peer owns a session it never asked for."""

    def _op_validate(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        out = super()._op_validate(req, peer)
        if self.state is State.GREETED:
            self.state = State.CONFIGURED
            self._session = _Session(owner=peer, last_seen=self._clock())
        return out


class BusyValidateRuntime(SolverRuntime):
    """Guards validate like configure: a second peer gets BUSY while a session is owned."""

    def _check_owner(self, req: Request, peer: bytes) -> None:
        super()._check_owner(req._replace(op="configure") if req.op == "validate" else req, peer)


class ValidateResetsSolver(DecaySolver):
    """Validates by building the model in place: a running session's points go back to x0."""

    def _validate_impl(
        self, model: Mapping[str, Any], coupling: CouplingSpec | None
    ) -> ConfigureResult:
        return self._configure_impl(model, coupling) if coupling else super()._validate_impl(
            model, coupling)


class ZeroRateSolver(DecaySolver):
    """Its schema says rate > 0 (exclusiveMinimum 0), its checks take rate = 0."""

    @staticmethod
    def _rate_ok(a: float) -> bool:
        return 0.0 <= a < 1e6


class ParentFieldSolver(DecaySolver):
    """Refuses a bad rate naming the model (``model``), not the parameter (``model.rate``)."""

    def _parse(self, model: Mapping[str, Any]) -> DecayModel:
        try:
            return super()._parse(model)
        except InvalidArgument as exc:
            if exc.field == "model.rate":
                raise InvalidArgument("model", exc.message) from None
            raise


class UnknownKeyFieldSolver(DecaySolver):
    """Refuses an unknown model key naming ``model``, not the key."""

    def _parse(self, model: Mapping[str, Any]) -> DecayModel:
        unknown = sorted(set(model) - set(DECAY_SCHEMA["properties"]))
        if unknown:
            raise InvalidArgument("model", f"unknown key {unknown[0]!r}")
        return super()._parse(model)


class SchemaRefusesExampleSolver(DecaySolver):
    """Publishes a schema whose rate bound (<= 1/s) the advertised example (2/s) breaks."""

    CAPABILITIES = dataclasses.replace(
        DecaySolver.CAPABILITIES,
        model_schema={**DECAY_SCHEMA, "properties": {
            **DECAY_SCHEMA["properties"], "rate": schema.number(unit="1/s", maximum=1.0)}},
    )


class NoValidateSolver(DecaySolver):
    """Not broken: implements no validate (UNSUPPORTED) and publishes no schema."""

    CAPABILITIES = dataclasses.replace(DecaySolver.CAPABILITIES, model_schema=None)

    def _validate_impl(
        self, model: Mapping[str, Any], coupling: CouplingSpec | None
    ) -> ConfigureResult:
        return Solver._validate_impl(self, model, coupling)


class OneOneRuntime(SolverRuntime):
    """Not broken: a server of protocol 1.1 (negotiates at most 1.1, knows no validate)."""

    def __init__(self, *args: Any, **kw: Any):
        super().__init__(*args, **kw)
        del self._handlers["validate"]

    def _op_hello(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        result, arrays = super()._op_hello(req, peer)
        return {**result, "protocol": [1, min(1, result["protocol"][1])]}, arrays


class OneTwoRuntime(SolverRuntime):
    """Not broken: a server of protocol 1.2 (negotiates at most 1.2, issues no session
    token: its sessions are its masters' routing ids)."""

    def _op_hello(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        result, arrays = super()._op_hello(req, peer)
        return {**result, "protocol": [1, min(2, result["protocol"][1])]}, arrays

    def _op_configure(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        return super()._op_configure(req._replace(version=(1, min(2, req.version[1]))), peer)


class InexactRestoreSolver(DecaySolver):
    """Declares rollback=True but restore forgets the state of the points."""

    def _restore_impl(self, state: Any) -> None:
        self.steps_taken = state[1]  # x is left where the last step put it


class StaleResaveSolver(DecaySolver):
    """Reuses the replaced state when a tag is saved again, but forgets to copy into it."""

    def _save_into(self, previous: Any) -> Any:
        return (previous[0], self.steps_taken)  # x of the first save, not the current one


class ExportOmitsStateSolver(DecaySolver):
    """Exports only its step count: an imported state takes x from the live session."""

    def _export_impl(self, inner: Any) -> tuple[Any, dict[str, Any]]:
        return {"steps": inner[1]}, {}

    def _import_impl(self, meta: Any, arrays: Mapping[str, Any]) -> Any:
        return (self.x.copy(), meta["steps"])


class IgnoresImportSolver(DecaySolver):
    """Accepts an imported state but stores the live one under the tag instead."""

    def import_state(self, meta: Mapping[str, Any], arrays: Mapping[str, Any]) -> Any:
        super().import_state(meta, arrays)  # the same checks and refusals
        return self.save()


class ConfigureTakesUnknownKeysSolver(DecaySolver):
    """Configure drops the model keys it does not know instead of refusing them (validate
    still refuses them: only the configure side is broken)."""

    def _configure_impl(self, model: Mapping[str, Any], coupling: CouplingSpec) -> ConfigureResult:
        known = set(DECAY_SCHEMA["properties"])
        return super()._configure_impl({k: v for k, v in model.items() if k in known}, coupling)


class AnyInputOrderSolver(DecaySolver):
    """Configures any coupling.input_order, declared or not."""

    def _check_capabilities(self, coupling: CouplingSpec) -> None:
        declared = self.capabilities.input_orders[0]
        super()._check_capabilities(dataclasses.replace(coupling, input_order=declared))


class CouplingFieldSolver(DecaySolver):
    """Refuses an unknown variable name naming ``coupling``, not ``coupling.inputs[i]``."""

    @staticmethod
    def _check_variable_names(coupling: CouplingSpec) -> None:
        try:
            Solver._check_variable_names(coupling)
        except InvalidArgument as exc:
            raise InvalidArgument("coupling", exc.message) from None


class KeepsFailedConfigureRuntime(SolverRuntime):
    """A failed configure leaves the state as it was: the previous model stays in use."""

    def _after_failure(self, op: str) -> None:
        return None


class HelloRestartsRuntime(SolverRuntime):
    """Takes every hello for a new master: a running session is dropped, back to GREETED."""

    def _op_hello(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        if self.state is not State.NEW:
            self._drop_session()
        return super()._op_hello(req, peer)


class AnyTimeSolver(DecaySolver):
    """Steps from its own time whatever ``t`` the request says."""

    def _check_step_args(self, t: float, H: float) -> float:
        return super()._check_step_args(float(self.time or 0.0), H)


class AnyMacroStepSolver(DecaySolver):
    """Takes a macro step H <= 0 as a step that changes nothing (non-finite ones the runtime
    still refuses)."""

    def _check_step_args(self, t: float, H: float) -> float:
        return super()._check_step_args(t, H if H > 0.0 else 1.0)

    def _step_impl(self, t: float, H: float, inputs: Mapping[str, InputSignal]) -> StepResult:
        if H <= 0.0:
            return StepResult(dict(self.last_outputs))
        return super()._step_impl(t, H, inputs)


class ExtraInputsSolver(DecaySolver):
    """Ignores input arrays beyond coupling.inputs instead of refusing them."""

    def _check_inputs(self, coupling: CouplingSpec, inputs: Mapping[str, InputSignal],
                      t: float, H: float) -> None:
        configured = {k: v for k, v in inputs.items() if k in coupling.inputs}
        super()._check_inputs(coupling, configured, t, H)


class LinearOnlySolver(DecaySolver):
    """Not broken: declares input orders 0 and 1 only (its example configures order 1)."""

    CAPABILITIES = dataclasses.replace(
        DecaySolver.CAPABILITIES,
        input_orders=(0, 1),
        extra={"conformance": {
            **DecaySolver.CAPABILITIES.extra["conformance"],
            "coupling": dataclasses.replace(CONFORMANCE_COUPLING, input_order=1).to_wire(),
        }},
    )


class LinearOnlyTakesOrder2Solver(LinearOnlySolver):
    """Declares input orders 0 and 1, and steps order-2 inputs all the same."""

    def _check_order(self, order: int) -> None:
        return None


class ReorderingServer(SolverServer):
    """Answers the requests that arrive together last-first (breaks in-order handling)."""

    def _serve_one(self, frames: list[Any]) -> bool:
        batch = [frames]
        time.sleep(0.05)  # let a pipelined burst arrive
        while self._socket.poll(0):
            batch.append(self._socket.recv_multipart(copy=False))
        stop = False
        for f in reversed(batch):
            stop = super()._serve_one(f) or stop
        return stop


def server_class(runtime: type[SolverRuntime]) -> type[SolverServer]:
    return type(f"{runtime.__name__}Server", (SolverServer,), {"runtime_class": runtime})


@contextlib.contextmanager
def threaded_server(
    solver: Solver, runtime: type[SolverRuntime] = SolverRuntime,
    server: type[SolverServer] | None = None, **kw: Any
) -> Iterator[str]:
    """A server in a thread of this process on an ephemeral loopback port; yields its endpoint.

    ``server``: a SolverServer subclass to use instead (then ``runtime`` is ignored).
    """
    kw.setdefault("limits", Limits(max_message_bytes=65536))
    cls = server if server is not None else server_class(runtime)
    srv = cls(solver, "tcp://127.0.0.1:*", **kw)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    try:
        yield srv.endpoint
    finally:
        srv.close()
        thread.join(timeout=5)


class UninterruptibleSolver(DecaySolver):
    """Never checks whether the server is stopping (breaks Solver rule 11): its step_sleep
    runs to its end whatever signal the process gets."""

    def _sleep(self, seconds: float) -> None:
        time.sleep(seconds)


def main() -> None:
    """``python proto_broken.py CLASS [serve options]``: serve the solver class CLASS above."""
    import sys

    from railcosim.protocol.serve_cli import make_serve_command

    cls = globals()[sys.argv[1]]
    make_serve_command("decay", cls, cls.__doc__)(sys.argv[2:])


if __name__ == "__main__":
    main()
