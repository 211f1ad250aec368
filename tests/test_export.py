"""MCAP export: a short run written by ``vicmpc sim``, exported by ``vicmpc export`` and read
back with the mcap reader and its protobuf decoder (the schemas in the file are all it uses)."""

import json
import sys

import numpy as np
import pinocchio as pin
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from vicmpc.common.scenarios import make_scenario
from vicmpc.common.trace import TICK_FIELDS
from vicmpc.services.supervisor.cli import main
from vicmpc.services.supervisor.export import EXTRA
from vicmpc.services.supervisor.export_channels import QUANTITIES


def _simulate(tmp_path_factory, scenario, strategy):
    out = tmp_path_factory.mktemp(f"{scenario}-{strategy}")
    assert main(["sim", scenario, "--strategy", strategy, "--duration", "0.2", "--out",
                 str(out), "--no-plots", "--quiet"]) == 0
    assert main(["export", str(out / "trace.npz"), "--format", "mcap", "--out",
                 str(out / "run.mcap")]) == 0
    with np.load(out / "trace.npz") as data:
        trace = {k: data[k] for k in data.files}
    return trace, _read(out / "run.mcap"), out


def _read(path):
    """Channels (topic → channel record), decoded messages per topic, file metadata."""
    messages, channels = {}, {}
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            messages.setdefault(channel.topic, []).append((message.log_time, decoded))
        for channel in reader.get_summary().channels.values():
            channels[channel.topic] = channel
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return channels, messages, metadata


@pytest.fixture(scope="module")
def contact(tmp_path_factory):
    return _simulate(tmp_path_factory, "paper-fr3-contact", "naive")


@pytest.fixture(scope="module")
def slide(tmp_path_factory):
    return _simulate(tmp_path_factory, "paper-1dof", "mpc")


def _values(decoded, fields):
    return np.array([getattr(decoded, f) for f in fields])


def test_every_quantity_is_a_channel_with_one_message_per_tick_at_its_loop_time(contact):
    trace, (channels, messages, _), _ = contact
    ticks = len(trace["t"])
    expected = {f"/{k}" for k in QUANTITIES} | {"/tf", "/gain_source", "/safety"}
    assert expected <= set(messages)
    assert "/solve" in channels and "/solve" not in messages  # naive: no solves
    loop_ns = np.round(trace["t"] * 1e9).astype(np.int64)
    for topic in expected:
        times = np.array([t for t, _ in messages[topic]])
        assert len(times) == ticks, topic
        assert np.array_equal(times, loop_ns), topic


def test_decoded_values_equal_the_trace(contact):
    trace, (channels, messages, _), _ = contact
    for key in QUANTITIES:
        topic = f"/{key}"
        fields = list(json.loads(channels[topic].metadata["units"]))
        decoded = np.array([_values(d, fields) for _, d in messages[topic]])
        expected = trace[key].reshape(len(trace["t"]), -1)
        assert np.array_equal(decoded, expected, equal_nan=True), key
    sources = [d.name for _, d in messages["/gain_source"]]
    assert sources[0] == "reference"  # naive applies K_ref from the first tick
    assert {(d.index, d.name) for _, d in messages["/safety"]} == {(0, "")}  # never stopped


def test_flange_transform_is_the_pose_of_q(contact):
    trace, (_, messages, _), _ = contact
    x_err = trace["x_err"]
    R_ref = make_scenario("paper-fr3-contact").reference.rotation
    for k, (_, tf) in enumerate(messages["/tf"]):
        assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "flange")
        p = np.array([tf.translation.x, tf.translation.y, tf.translation.z])
        assert np.allclose(p, trace["ee_position"][k], atol=1e-12)
        quat = pin.Quaternion(tf.rotation.w, tf.rotation.x, tf.rotation.y, tf.rotation.z)
        assert abs(quat.norm() - 1.0) < 1e-12
        # the loop's x̃_o = log₃(R_refᵀR) gives R back from the scenario's R_ref
        assert np.allclose(quat.toRotationMatrix(), R_ref @ pin.exp3(x_err[k, 3:]), atol=1e-9)
    assert np.ptp(trace["ee_position"], axis=0).max() > 0  # the arm moved: a real check


def test_units_follow_the_coordinates(contact, slide):
    channels = contact[1][0]
    units = {k: json.loads(channels[f"/{k}"].metadata["units"]) for k in QUANTITIES}
    assert units["x_err"]["x"] == "m" and units["x_err"]["rx"] == "rad"
    assert units["K_d"]["x_x"] == "N/m" and units["K_d"]["rx_rx"] == "Nm/rad"
    assert units["K_d"]["x_rx"] == "N/rad" and units["K_d"]["rx_x"] == "Nm/m"
    assert units["D_d"]["z_z"] == "N s/m" and units["tau"]["j7"] == "Nm"
    assert units["v"]["slot_rz"] == "1/s^2" and units["wrench"]["tx"] == "Nm"
    slide_channels = slide[1][0]
    assert json.loads(slide_channels["/q"].metadata["units"]) == {"j1": "m"}
    assert json.loads(slide_channels["/tau"].metadata["units"]) == {"j1": "N"}


def test_solves_are_logged_at_their_sample_times(slide):
    trace, (_, messages, metadata), _ = slide
    solves = messages["/solve"]
    assert len(solves) == len(trace["solve_t"]) > 0
    assert [t for t, _ in solves] == list(np.round(trace["solve_t"] * 1e9).astype(int))
    assert [d.found for _, d in solves] == trace["solve_found"].tolist()
    assert [d.status for _, d in solves] == trace["solve_status"].tolist()
    assert np.array_equal([d.cost for _, d in solves], trace["solve_cost"])
    assert json.loads(metadata["vicmpc"]["scenario"]) == "paper-1dof"


def test_every_tick_field_has_units():
    assert set(TICK_FIELDS) - {"t", "gain_source", "safety"} <= set(QUANTITIES)


def test_missing_extra_is_a_clear_error(contact, monkeypatch, capsys):
    out = contact[2]
    monkeypatch.setitem(sys.modules, "mcap.writer", None)
    assert main(["export", str(out / "trace.npz"), "--out", str(out / "none.mcap")]) == 2
    assert EXTRA in capsys.readouterr().err
    assert not (out / "none.mcap").exists()


def test_unreadable_trace_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "trace.npz"
    bad.write_text("not a trace")
    assert main(["export", str(bad), "--out", str(tmp_path / "x.mcap")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_a_quantity_of_the_wrong_shape_is_a_clear_error(contact, tmp_path, capsys):
    trace = dict(contact[0])
    trace["K_d"] = trace["K_d"][:, :3, :3]
    np.savez(tmp_path / "trace.npz", **trace)
    assert main(["export", str(tmp_path / "trace.npz"), "--out", str(tmp_path / "x.mcap")]) == 2
    assert "K_d" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()
