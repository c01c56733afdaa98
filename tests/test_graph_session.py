"""The session policy the exported graph runs under (cgtrack_deploy.runtimes.ort_network, session_options;
docs/performance.md, Session policy): what each spinning setting writes into onnxruntime's session config."""

from __future__ import annotations

import pytest

from cgtrack_deploy.runtimes.ort_network import DEFAULT_SPINNING, OrtNetwork, session_options

KEYS = (
    "session.intra_op.allow_spinning",
    "session.inter_op.allow_spinning",
    "session.force_spinning_stop",
    "session.intra_op_thread_affinities",
    "session.dynamic_block_base",
    "session.intra_op.spin_duration_us",
)


def entries(options) -> dict:
    """The KEYS that are set, with their values (onnxruntime raises for a key that is not set)."""
    found = {}
    for key in KEYS:
        try:
            found[key] = options.get_session_config_entry(key)
        except RuntimeError:
            pass
    return found


def test_default_spins_during_a_call_and_stops_when_it_returns(red_onnx):
    assert DEFAULT_SPINNING is True
    net = OrtNetwork(red_onnx, threads=2)
    options = net.session.get_session_options()
    assert entries(options) == {
        "session.intra_op.allow_spinning": "1",
        "session.inter_op.allow_spinning": "1",
        "session.force_spinning_stop": "1",
    }  # and no thread is pinned to a core
    assert options.intra_op_num_threads == 2 and options.inter_op_num_threads == 1
    assert net.describe()["spinning"] is True


def test_no_spinning_blocks_at_once():
    assert entries(session_options(threads=1, spinning=False)) == {
        "session.intra_op.allow_spinning": "0",
        "session.inter_op.allow_spinning": "0",
    }


@pytest.mark.parametrize("value", ["no", 1, None])
def test_spinning_must_be_a_bool(value):
    with pytest.raises(ValueError, match=f"spinning={value!r}"):
        session_options(threads=2, spinning=value)
