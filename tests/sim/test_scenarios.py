"""Each scenario, shortened, shows the behaviour it exists to show."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rover_agent.config import RoverConfig
from rover_agent.control.basis import ROVER_K
from rover_agent.sim import ScenarioError, load_scenario, parse_scenario, run_scenario
from rover_agent.sim.scenario import SCENARIO_DIR, Scenario

REPO = Path(__file__).resolve().parents[2]


def moved_events(scn: Scenario, at_s: float) -> Scenario:
    """The same scenario with its (single) event brought forward to ``at_s``."""
    return dataclasses.replace(scn, events=tuple(dataclasses.replace(e, at_s=at_s) for e in scn.events))


def window(r, a: float, b: float) -> np.ndarray:  # type: ignore[no-untyped-def]
    return (r.t > a) & (r.t <= b)


def test_scale_every_size_converges_and_bigger_is_never_later() -> None:
    scn = load_scenario("scale")
    first = {}
    for n in (10, 25):
        r = run_scenario(scn, n, duration_s=400)
        reached = r.t[r.normalized <= 0.2]
        assert reached.size, f"{n} agents never reached normalized metric 0.2"
        first[n] = reached[0]
        # Time in the attract regions ~ their mass; little in the repel regions (transits).
        attract = r.time_fractions["attract_nw"] + r.time_fractions["attract_se"]
        mass = r.region_mass["attract_nw"] + r.region_mass["attract_se"]
        repel = r.time_fractions["repel_ne"] + r.time_fractions["repel_sw"]
        assert attract == pytest.approx(mass, abs=0.1)
        assert repel < 0.1
    assert first[25] <= first[10]


def test_respec_agents_leave_the_centre_within_a_minute() -> None:
    scn = moved_events(load_scenario("respec"), 300.0)
    r = run_scenario(scn, 50, duration_s=420)
    inside = r.region_fractions["centre"]
    assert inside[window(r, 200, 300)].mean() > 0.8  # converged on the attract centre first
    after = r.t[(r.t > 300) & (inside < 0.1)]
    assert after.size and after[0] - 300 <= 60, "agents still in the centre 60 s after it became repel"
    assert inside[window(r, 360, 420)].max() < 0.1


def test_bullseye_time_in_disc_and_ring_matches_their_mass() -> None:
    scn = load_scenario("bullseye")
    r = run_scenario(scn, 50, duration_s=600)
    settled = r.positions[r.t > 200]
    for name in ("disc", "ring"):
        share = scn.regions[name].contains(settled).mean()
        assert share == pytest.approx(r.region_mass[name], abs=0.05), name


def test_emp_metric_spikes_then_recovers_without_the_operator() -> None:
    scn = moved_events(load_scenario("emp"), 400.0)
    r = run_scenario(scn, 50, duration_s=900)
    assert "disabled" in str(r.events[0]["event"]) and int(str(r.events[0]["event"]).split()[1]) > 10
    before = r.normalized[window(r, 390, 400)].min()
    spike = r.normalized[window(r, 400, 500)].max()
    assert spike > 20 * before
    assert r.normalized[-1] < before
    # The survivors re-cover the north-west region the EMP emptied.
    assert r.region_fractions["north_west"][window(r, 800, 900)].mean() > 0.25
    assert np.isnan(r.positions[-1]).any(axis=1).sum() == int(str(r.events[0]["event"]).split()[1])


def test_tags_detections_grow_with_swarm_size() -> None:
    scn = load_scenario("tags")
    curves = {n: run_scenario(scn, n, duration_s=300).detections for n in (10, 25, 50)}
    for n, c in curves.items():
        assert np.all(np.diff(c) >= 0), n
    # Larger swarms find tags sooner and more of them, along curves of the same shape.
    assert curves[10][99] < curves[25][99] < curves[50][99]
    assert curves[10].mean() < curves[25].mean() < curves[50].mean()
    assert curves[50][-1] > 0.6 * scn.tags_count * scn.tags_inside  # most tags where the operator drew


def test_heterogeneous_blocker_converges_on_the_dd_and_the_others_avoid_it() -> None:
    scn = load_scenario("heterogeneous")
    r = run_scenario(scn, 6, duration_s=700)
    assert r.roles.count("dd_blocker") == 1
    blocker = r.roles.index("dd_blocker")
    dd = np.array([25.0, 75.0])
    later = r.positions[r.t > 400]
    dist = np.linalg.norm(later - dd, axis=-1)
    explorers = [j for j in range(6) if j != blocker]
    assert dist[:, blocker].mean() < 20.0
    assert (dist[:, explorers] < 12.0).mean() < 0.01
    assert dist[:, explorers].mean() > 35.0


def test_markers_found_on_the_way_reshape_the_target() -> None:
    scn = load_scenario("markers")
    r = run_scenario(scn, 6, duration_s=1100)
    events = {str(e["event"]).split()[1]: float(e["t"]) for e in r.events if str(e["event"]).startswith("marker")}  # type: ignore[arg-type]
    assert set(events) == {"dd", "ee"}
    assert events["dd"] < 400.0 and events["ee"] == 700.0
    near_dd = r.region_fractions["near_dd"]
    assert near_dd[r.t > events["dd"] + 60].mean() < 0.02  # rarely near it once found
    # Once the drawing pulls the team elsewhere, almost never within 12 m, and never into the
    # repulsion's core (its Gaussian's sigma is 10 m): the device is soft-repelled, not walled off.
    assert near_dd[r.t > 460].mean() < 0.01
    later = r.positions[r.t > 460]
    assert np.nanmin(np.linalg.norm(later - np.array([20.0, 80.0]), axis=-1)) > 8.0
    near_ee = r.region_fractions["near_ee"]
    assert near_ee[window(r, 500, 700)].mean() < 0.02
    assert near_ee[window(r, 800, 1100)].mean() > 0.15
    west_east = r.region_fractions["west"] + r.region_fractions["east"]
    assert west_east[window(r, 800, 1100)].mean() > 0.3  # the drawing still holds its share


def test_cli_writes_metrics_trajectories_and_plots(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "rover_agent.cli", "sim", "emp", "--agents", "8", "--duration", "60", "--out", str(out), "--quiet"],
        capture_output=True, text=True, cwd=REPO, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    run = metrics["runs"][0]
    assert run["agents"] == 8 and run["K"] == 10 and len(run["t"]) == 60
    assert {"metric", "normalized_metric", "region_fractions", "time_fractions", "detections"} <= set(run)
    npz = np.load(out / "trajectories.npz")
    assert npz["positions"].shape == (60, 8, 2)
    np.testing.assert_allclose(npz["field"], [200.0, 200.0])
    assert npz["target"].ndim == 2 and npz["t"].shape == (60,)
    for png in ("trajectories.png", "reconstruction.png", "metric.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("name", sorted(p.stem for p in SCENARIO_DIR.glob("*.toml")))
def test_every_shipped_scenario_parses(name: str) -> None:
    scn = load_scenario(name)
    assert scn.name == name and scn.description


@pytest.mark.parametrize(
    "text, needle",
    [
        ("[agents]\ncount = 3\n", "field: missing"),
        ("[field]\nwidth_m = -5\nheight_m = 10\n[agents]\n", "field.width_m"),
        ("[field]\nwidth_m = 5\nheight_m = 10\n[agents]\ncount = 0\n", "agents.count"),
        ("[field]\nwidth_m = 50\nheight_m = 50\n[agents]\n[target]\nattract = ['nowhere']\n", "no region named"),
        ("[field]\nwidth_m = 50\nheight_m = 50\n[agents]\n[[events]]\nat_s = 1\naction = 'explode'\n", "events[0].action"),
        ("[field]\nwidth_m = 50\nheight_m = 50\n[agents]\n[[regions]]\nname = 'a'\nshape = 'blob'\n", "regions[0].shape"),
        ("[field\n", "not valid TOML"),
        ("[field]\nwidth_m = 50\nheight_m = 50\n[agents]\n[control]\nK = 17\n", "control.K: must lie in 2..16"),
        ("[field]\nwidth_m = 50\nheight_m = 50\n[agents]\n[control]\nK = 1\n", "control.K"),
    ],
)
def test_bad_scenarios_name_the_key(text: str, needle: str) -> None:
    with pytest.raises(ScenarioError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        parse_scenario(text)


def test_a_scenario_without_k_runs_the_rovers_basis() -> None:
    """No control.K: the scenario runs what a rover runs (``basis.ROVER_K``, 16 modes, which no
    lattice of up to 63 agents hides from); a K given holds for every size."""
    free = parse_scenario("[field]\nwidth_m = 50\nheight_m = 50\n[agents]\ncount = [5, 25, 1000]\n")
    assert free.K == ROVER_K == 16 == RoverConfig().K
    r = run_scenario(free, 25, duration_s=2.0)
    assert r.phik_end.shape == (16, 16) and r.coverage_end.shape == (16, 16)
    fixed = parse_scenario("[field]\nwidth_m = 50\nheight_m = 50\n[agents]\n[control]\nK = 10\n")
    assert fixed.K == 10
    assert run_scenario(fixed, 25, duration_s=2.0).phik_end.shape == (10, 10)
    assert load_scenario("scale").K == 10  # the paper's demonstrations keep the paper's basis


def test_unknown_scenario_lists_the_known_ones() -> None:
    with pytest.raises(ScenarioError, match="known scenarios: .*respec"):
        load_scenario("no-such-scenario")
