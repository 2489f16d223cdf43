"""Diagnosis on the wire and learning live (issue 11, items 3 and 4), launchless, in one process.

A measurement with a hidden rigid-joint effect (a payload 0.5 kg heavier than the model's:
delta_twin.testing.synthetic, 1 kHz, its noise) is played twice through the live loop: ``player``
(under /measured), ``plant`` (the nominal model, ``auto_apply`` on), ``monitor`` (diagnosing
each motion as it ends, in a process of its own, over two candidates to stay cheap). The tests:

- after the first pass the monitor publishes the diagnosis on /diagnostics (status
  ``delta_twin/diagnosis``: verdict explained, payload_mass selected with its mass and
  uncertainty, the residual before and after, the overlay) and the same JSON as diagnosis.json
  on /delta/diagnosis;
- the plant takes the overlay (``overlay_files`` grows by the file it wrote) and runs the second
  pass with it: on every channel the diagnosis explains, the residual RMS of the second pass (from
  /delta/deviation) is at least 80 % lower than the first's;
- the monitor diagnoses the second pass against the twin the plant ran (its overlays): "nominal";
- ``overlay_files`` set through the parameter service is refused when the file does not load
  (the running model kept), taken when it does.

ROS_DOMAIN_ID 63.
"""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from delta_twin.ros.env import confine_dds_to_loopback

confine_dds_to_loopback()

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_msgs.msg import Float64MultiArray, String  # noqa: E402

from delta_twin.core import contract  # noqa: E402
from delta_twin.core.contract import CLOCK, JOINT_REFERENCE, MEASURED_PREFIX  # noqa: E402
from delta_twin.ros.monitor_node import MonitorNode  # noqa: E402
from delta_twin.ros.plant_node import PlantNode  # noqa: E402
from delta_twin.ros.player_node import PlayerNode  # noqa: E402
from delta_twin.testing.synthetic import config_with, make_measurement, write_bag  # noqa: E402
from delta_twin.twin import monitor as mn  # noqa: E402
from ros_harness import MessageCollector, RosHarness  # noqa: E402

DOMAIN = 63
RATE_HZ = 1000.0
MASS_ERROR_KG = 0.5            # the hidden effect
CANDIDATES = ["payload_mass", "motor_viscous_friction"]
#: the issue's bar: the second pass's residual RMS at least 80 % lower on the explained channels
REDUCTION = 0.8
TIMEOUT_S = 90.0


@pytest.fixture(scope="module")
def two_passes(tmp_path_factory):
    m = make_measurement(config_with(effects={"payload_mass": {"mass_error_kg": MASS_ERROR_KG}}),
                         joint_rate_hz=RATE_HZ, tracker_rate_hz=RATE_HZ, seed=11)
    bag = write_bag(tmp_path_factory.mktemp("learn") / "measured_bag", m)
    n = len(m.t_joints)
    h = RosHarness(DOMAIN)
    try:
        col = h.add(MessageCollector("learn_collector", {contract.DEVIATION: Float64MultiArray,
                                                         contract.DIAGNOSTICS: DiagnosticArray},
                                     latched={contract.DIAGNOSIS: String},
                                     diagnostics_from=contract.DIAGNOSIS_STATUS, **h.kw()))
        monitor = h.add(MonitorNode(**h.kw(match_window_s=5.0, diagnostics_rate_hz=5.0,
                                           diagnosis_candidates=CANDIDATES)))
        plant = h.add(PlantNode(**h.kw(reference_topic=MEASURED_PREFIX + JOINT_REFERENCE, auto_apply=True,
                                       wait_for_subscribers=1, settle_s=0.3)))
        passes = []
        for k in (1, 2):
            player = h.add(PlayerNode(**h.kw(bag_path=str(bag), topic_prefix=MEASURED_PREFIX, rate=1.0,
                                             clock_topic=MEASURED_PREFIX + CLOCK)))

            def state():
                return (f"; pass {k}: plant received {plant.received}, runs {plant.runs_published} "
                        f"({plant.last_error!r}), overlays {plant.overlay_files}; monitor rows "
                        f"{monitor.deviations_published}, diagnoses {monitor.diagnoses_published}")
            h.wait_for(lambda: player.done, what=f"player {k}", on_fail=state)
            h.wait_for(lambda: col.count(contract.DEVIATION) >= k * n, timeout=TIMEOUT_S,
                       what=f"pass {k}'s deviation rows", on_fail=state)
            h.wait_for(lambda: col.count(contract.DIAGNOSTICS) >= k and col.count(contract.DIAGNOSIS) >= k,
                       timeout=TIMEOUT_S, what=f"diagnosis {k}", on_fail=state)
            if k == 1:
                h.wait_for(lambda: len(plant.overlay_files) == 1, what="the plant taking the overlay",
                           on_fail=state)
            passes.append(SimpleNamespace(overlays=list(plant.overlay_files), runs=plant.runs_published,
                                          model=plant.last_result))
            h.remove(player)
        yield SimpleNamespace(m=m, n=n, col=col, plant=plant, monitor=monitor, passes=passes, h=h)
    finally:
        h.close()


def _status(diag: DiagnosticArray):
    return next(s for s in diag.status if s.name == contract.DIAGNOSIS_STATUS)


def _values(st) -> dict:
    return {kv.key: kv.value for kv in st.values}


def _rms_per_pass(rows, n: int) -> list[dict]:
    data = np.array([r.data for r in rows])
    out = []
    for k in range(2):
        block = data[k * n:(k + 1) * n]
        assert np.all(np.isfinite(block))
        out.append({c: float(np.sqrt(np.mean(block[:, [1 + mn.COLUMNS.index(col) for col in mn.channel_columns(c)]]
                                              ** 2))) for c in contract.CHANNELS})
    return out


def test_diagnosis_on_the_wire(two_passes):
    r = two_passes
    st = _status(r.col.msgs[contract.DIAGNOSTICS][0])
    v = _values(st)
    assert v["verdict"] == "explained" and st.level == bytes([1]), st.message
    assert v["selected"] == "payload_mass"
    mass = float(v["payload_mass.mass_error_kg"])
    std = float(v["payload_mass.mass_error_kg.std"])
    assert abs(mass - MASS_ERROR_KG) < max(5 * std, 0.02), (mass, std)
    assert "payload_mass (mass_error_kg = " in st.message
    for ch in ("TA", "TB", "TC"):
        assert float(v[f"residual_rms_after.{ch}"]) < 0.5 * float(v[f"residual_rms_before.{ch}"]), ch
    assert yaml.safe_load(v["overlay"])["effects"]["payload_mass"]["mass_error_kg"] == pytest.approx(mass, rel=1e-12)
    # /delta/diagnosis: the JSON of diagnosis.json, the same numbers
    doc = json.loads(r.col.msgs[contract.DIAGNOSIS][0].data)
    assert set(doc) == {"noise_floor", "residual_rms_before", "residual_rms_final", "ranking", "selected",
                        "verdict", "standing_out", "plant_runs", "noise_floor_final"}
    assert doc["verdict"] == "explained" and doc["selected"] == ["payload_mass"]
    assert doc["residual_rms_before"]["TA"] == pytest.approx(float(v["residual_rms_before.TA"]), rel=1e-12)
    # one diagnosis per motion: two passes, two diagnoses
    assert r.monitor.diagnoses_published == 2 and r.monitor.motions == 2


def test_learning_live_second_pass_residual_falls(two_passes):
    r = two_passes
    first, second = r.passes
    assert first.overlays == second.overlays and len(first.overlays) == 1      # taken once (same overlay twice)
    assert yaml.safe_load(open(first.overlays[0]).read())["effects"]["payload_mass"]
    assert first.runs == 1 and second.runs == 2
    assert second.model.info["effects"].keys() == {"payload_mass"}             # the second pass ran with it
    doc = json.loads(r.col.msgs[contract.DIAGNOSIS][0].data)
    explained = [b for b, info in doc["standing_out"].items() if info["explained"]]
    channels = sorted({b.split(".")[0] for b in explained})
    assert channels and set(channels) <= set(contract.CHANNELS) and "TA" in channels
    rms = _rms_per_pass(r.col.msgs[contract.DEVIATION], r.n)
    for c in channels:
        assert rms[1][c] <= (1 - REDUCTION) * rms[0][c], (c, rms[0][c], rms[1][c])
    print("residual RMS first -> second pass: " + ", ".join(
        f"{c} {rms[0][c]:.4g} -> {rms[1][c]:.4g} ({100 * (1 - rms[1][c] / rms[0][c]):.1f} % lower)"
        for c in channels))
    # the second diagnosis: against the twin the plant ran (the monitor follows the plant's overlays): the
    # payload is in it now, so nothing is added again and every channel is at its noise floor
    assert r.monitor.diagnosis_config_files()[-1] == first.overlays[0]
    v2 = _values(_status(r.col.msgs[contract.DIAGNOSTICS][1]))
    assert v2["verdict"] == "nominal" and v2["selected"] == "", v2


def test_overlay_files_set_at_run_time(two_passes, tmp_path):
    plant = two_passes.plant
    before = list(plant.overlay_files)
    bad = tmp_path / "bad.yaml"
    bad.write_text("effects: {payload_mass: {mass_error_kg: 1000.0}}\n")       # outside its range
    res = plant.set_parameters([Parameter("overlay_files", Parameter.Type.STRING_ARRAY, [str(bad)])])[0]
    assert not res.successful and "overlay_files refused" in res.reason and "mass_error_kg" in res.reason
    assert plant.overlay_files == before
    good = tmp_path / "good.yaml"
    good.write_text("effects: {motor_viscous_friction: {viscous_N_m_s: 0.1}}\n")
    res = plant.set_parameters([Parameter("overlay_files", Parameter.Type.STRING_ARRAY, [str(good)])])[0]
    assert res.successful and plant.overlay_files == [str(good)]
    assert {e.name for e in plant.cfg.effects} == {"motor_viscous_friction"}
