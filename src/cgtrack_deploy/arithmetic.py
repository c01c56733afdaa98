"""Which arithmetic a runtime computes an fp32 model with, and the gates that allow a reduced one.

ncnn (fp16 storage and arithmetic) and OpenVINO (f16, bf16 inference precision) can compute an fp32 file in a
reduced arithmetic on CPUs that have it. That is a property of the runtime on a CPU, not of the file, and its
accuracy is not the fp32 tolerances': so a runtime uses it by default ("auto") only when the file carries a passed
gate for that runtime and arithmetic, the same held-out gate as an int8 file's (docs/precision.md, The gate),
measured on a CPU that really computes it (cgtrack_deploy.gate.arithmetic). Otherwise it computes fp32 and says
why in describe().

The gates live in the contract, `precision_details["arithmetic_gates"]["<runtime> <arithmetic>"]`, a field the
self-test digest leaves out, so recording one does not change what the file tracks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Dict, Optional

from .errors import InputError

if TYPE_CHECKING:  # the command lines import POLICIES before anything that loads numpy
    from .metadata import ModelContract

ARITHMETICS = ("fp32", "fp16", "bf16")
# auto: a reduced arithmetic only with a passed gate; native: whatever the runtime picks on this CPU, ungated
POLICIES = ("auto", "native") + ARITHMETICS
GATES_KEY = "arithmetic_gates"


@dataclass(frozen=True)
class Choice:
    arithmetic: str  # what the runtime computes with: one of ARITHMETICS
    reason: str  # why, for describe()


def gate_key(runtime: str, arithmetic: str) -> str:
    return f"{runtime} {arithmetic}"


def gate_record(contract: ModelContract, runtime: str, arithmetic: str) -> Optional[Dict[str, Any]]:
    """The gate the file carries for `runtime` computing in `arithmetic`, or None."""
    gates = contract.precision_details.get(GATES_KEY) or {}
    record = gates.get(gate_key(runtime, arithmetic)) if isinstance(gates, dict) else None
    return record if isinstance(record, dict) else None


def check_policy(policy: str, runtime: str, allowed=POLICIES) -> str:
    if policy not in allowed:
        raise InputError(f"arithmetic={policy!r}: {runtime} takes one of {', '.join(allowed)}")
    return policy


def choose(policy: str, runtime: str, contract: ModelContract, reduced: Optional[str]) -> Choice:
    """The arithmetic `runtime` uses for `contract`'s file under `policy`, where `reduced` is the reduced arithmetic
    it would compute on this CPU (None: it has none here)."""
    if policy == "fp32":
        return Choice("fp32", "fp32 asked for")
    if policy == "native":
        return Choice(reduced or "fp32", f"{runtime}'s own choice on this CPU (not gated)")
    if policy != "auto":  # an explicit reduced arithmetic
        if reduced != policy:
            return Choice("fp32", f"{policy} asked for, but {runtime} has no {policy} arithmetic on this CPU")
        record = gate_record(contract, runtime, policy)
        if record is None:
            return Choice(policy, f"{policy} asked for (not gated)")
        verdict = "passed" if record.get("passed") else "FAILED"
        return Choice(policy, f"{policy} asked for (its gate {verdict} on {record.get('cpu', 'an unnamed CPU')})")
    if reduced is None:
        return Choice("fp32", f"{runtime} has no reduced arithmetic on this CPU")
    record = gate_record(contract, runtime, reduced)
    if record is None:
        return Choice(
            "fp32",
            f"{runtime} would compute {reduced} on this CPU, but the file carries no {gate_key(runtime, reduced)} "
            f"gate (`cgtrack-bench --gate` on this machine measures one)",
        )
    where = record.get("cpu", "an unnamed CPU")
    if not record.get("passed"):
        return Choice(
            "fp32", f"its {gate_key(runtime, reduced)} gate failed on {where}: {'; '.join(record.get('failures', []))}"
        )
    return Choice(reduced, f"its {gate_key(runtime, reduced)} gate passed on {where}")


def gate_status(contract: ModelContract, runtime: str, arithmetic: str = "fp32") -> Dict[str, Any]:
    """Whether `runtime` computing the file of `contract` in `arithmetic` passed its gate: {"passed": True, False or
    None (never measured), "by": what says so}. fp32 arithmetic on an fp32 file needs none; an int8 file answers to
    its export gate, an fp16 file to its validation against PyTorch at fp16 tolerances, a reduced arithmetic to its
    recorded gate."""
    if arithmetic != "fp32":
        record = gate_record(contract, runtime, arithmetic)
        key = gate_key(runtime, arithmetic)
        if record is None:
            return {"passed": None, "by": f"no {key} gate in the file (`cgtrack-bench --gate` measures one)"}
        return {"passed": bool(record.get("passed")), "by": f"{key} gate on {record.get('cpu', 'an unnamed CPU')}"}
    if contract.precision == "int8":
        gate = contract.precision_details.get("gate") or {}
        if gate.get("checked") is False or "passed" not in gate:
            return {"passed": None, "by": "int8 file exported without its gate"}
        return {"passed": bool(gate["passed"]), "by": "int8 gate at export"}
    if contract.precision == "fp16":
        if not contract.parity.get("checked"):
            return {"passed": None, "by": "fp16 file exported without validation"}
        return {"passed": bool(contract.parity.get("passed")), "by": "fp16 validation against PyTorch at export"}
    return {"passed": True, "by": "fp32 arithmetic on an fp32 file"}
