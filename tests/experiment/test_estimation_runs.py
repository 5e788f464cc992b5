"""Estimation from behaviour data as a run: the shipped bus-engine config end to end, a panel
file in place of the simulation, counterfactuals against a dense computation made here, the
bootstrap, and every bad panel file as one line with exit 2."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from torch_irl.data import Panel
from torch_irl.envs import bus_engine
from torch_irl.experiment import train_main
from torch_irl.inference import bootstrap_units, counterfactual, resample_units

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "bus_engine_mle.yaml"
SMALL = [
    "--set",
    "data.n_units=25",
    "--set",
    "data.n_periods=80",
    "--set",
    "world.n_bins=40",
    "--set",
    "logging.progress=false",
    "--set",
    "counterfactuals.scale=[0.5, 1.0, 2.0]",
]


def _run(tmp_path, name, *extra):
    run = tmp_path / name
    code = train_main([str(CONFIG), "--run-dir", str(run), *SMALL, *extra])
    return code, run


def test_the_shipped_config_writes_estimates_and_reads_its_own_panel_back(tmp_path, capsys):
    code, run = _run(tmp_path, "simulated")
    assert code == 0
    out = capsys.readouterr().out
    assert "theta_1" in out and "RC" in out and "hessian standard errors" in out
    metrics = json.loads((run / "metrics.json").read_text())
    rows = metrics["estimates"]["estimates"]
    methods = {r["method"] for r in rows}
    assert methods == {"hessian", "bhhh", "sandwich", "cluster"}
    for r in rows:  # the first method's estimates and standard errors, as docs/logging.md says
        if r["method"] == rows[0]["method"]:
            assert metrics[f"estimate/{r['name']}"] == pytest.approx(r["estimate"], rel=1e-12)
            assert metrics[f"std_error/{r['name']}"] == pytest.approx(r["std_error"], rel=1e-12)
    assert (run / "estimates.csv").read_text().splitlines()[0] == (
        "name,estimate,std_error,z,p_value,ci_low,ci_high,method"
    )
    counter = json.loads((run / "counterfactuals.json").read_text())["counterfactuals"]
    assert [c["name"] for c in counter] == ["RC × 0.5", "RC × 1", "RC × 2"]
    # A higher replacement cost, fewer replacements.
    assert counter[0]["rate_1"] > counter[1]["rate_1"] > counter[2]["rate_1"]
    assert (run / "counterfactual_RC.png").is_file() and (run / "panel.csv").is_file()
    # The first stage: the increments against counts of the panel's transitions made here.
    first = (run / "transitions.csv").read_text().splitlines()
    assert first[0] == "increment,probability,std_error,count"
    rows_csv = [line.split(",") for line in (run / "panel.csv").read_text().splitlines()[1:]]
    counts = [0, 0, 0]
    for (u, _, x, a), (u2, _, x2, _) in itertools.pairwise(rows_csv):
        if u == u2 and int(x2) < 39:  # (nothing reaches the top bin, 39, here)
            counts[int(x2) - (0 if a == "1" else int(x))] += 1
    assert [int(line.split(",")[3]) for line in first[1:]] == counts
    code, again = _run(tmp_path, "from_file", "--set", f"data.path={run / 'panel.csv'}")
    assert code == 0
    reread = json.loads((again / "metrics.json").read_text())
    assert reread["estimates"]["estimates"] == rows  # the same data, the same estimates
    assert "policy, not a reward" not in json.dumps(reread["skipped"])
    assert "from a file" in reread["skipped"]["eval/evd"]
    assert 0 < reread["eval/choice_agreement"] <= 1


@pytest.mark.parametrize(
    "content, message",
    [
        ("bus,month,mileage,replaced\n0,0,0,0\n", "did you mean 'mileage'"),
        ("bus,month,mileage_bin,replaced\n0,0,0,0\n0,1,1.5,0\n", "line 3"),
        ("bus,month,mileage_bin,replaced\n0,0,0,0\n0,1,99,0\n", "out of range"),
        ("bus,month,mileage_bin,replaced\n0,0,0,0\n0,1,1,0\n1,0,0,0\n", "1 row"),
        ("bus,month,mileage_bin,replaced\n0,0,0,0\n0,1,1,0\n", "without variation"),
        ("", "empty"),
        ("bus,month,mileage_bin,replaced\n0,0,0,0\n0,1,1\n", "line 3"),
        (b"bus,month,mileage_bin,replaced\n0,0,\xff,0\n", "UTF-8"),
    ],
    ids=["column", "non-integer", "range", "one-row", "no-variation", "empty", "truncated", "utf8"],
)
def test_a_bad_panel_file_is_one_line_and_exit_2(tmp_path, capsys, content, message):
    path = tmp_path / "panel.csv"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    code, run = _run(tmp_path, "run", "--set", f"data.path={path}")
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and message in err, err
    assert "Traceback" not in err and not run.exists()


def test_unobserved_pairs_are_refused_by_the_frequency_estimator(tmp_path, capsys):
    code, _ = _run(tmp_path, "run", "--set", "data.transitions=frequency")
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "never observed" in err, err


def test_unobserved_pairs_filled_as_asked_are_warned(tmp_path):
    # Filled as asked: never silently.
    code, run = _run(
        tmp_path, "filled", "--set", "data.transitions=frequency", "--set", "data.unobserved=stay"
    )
    assert code == 0
    warnings = json.loads((run / "metrics.json").read_text())["warnings"]
    assert any("never observed" in w and "(stay)" in w for w in warnings), warnings
    header = (run / "transitions.csv").read_text().splitlines()[0]
    assert header == "state,action,next_state,probability,std_error,count"


def test_counterfactual_against_a_dense_computation_and_the_delta_method():
    world = bus_engine(n_bins=25, discount=0.99)
    mdp, phi = world.mdp, world.features
    theta = torch.tensor([2.0, 6.0], dtype=torch.float64)
    scale = torch.tensor([1.0, 0.5], dtype=torch.float64)
    cov = torch.tensor([[0.09, 0.02], [0.02, 0.5]], dtype=torch.float64)
    out = counterfactual(mdp, lambda t: phi @ (t * scale), theta, covariance=cov)

    def outcomes(t):  # NumPy: soft VI by a dense fixed point, the occupancy by a solve
        r = (phi.numpy() @ (t * scale.numpy())).astype(float)
        P = mdp.to_dense().numpy()
        v = np.zeros(25)
        for _ in range(20_000):
            q = r + 0.99 * P @ v
            new = q.max(1) + np.log(np.exp(q - q.max(1, keepdims=True)).sum(1))
            if np.abs(new - v).max() < 1e-14:
                break
            v = new
        pi = np.exp(q - new[:, None])
        p_pi = np.einsum("sa,sat->st", pi, P)
        d = np.linalg.solve(np.eye(25) - 0.99 * p_pi.T, mdp.initial.numpy())
        d /= d.sum()
        return np.array([*(d @ pi), mdp.initial.numpy() @ new])

    expect = outcomes(theta.numpy())
    np.testing.assert_allclose(out.action_rates.numpy(), expect[:2], rtol=1e-9)
    assert out.value == pytest.approx(expect[2], rel=1e-9)
    jac = np.stack(
        [
            (outcomes(theta.numpy() + e) - outcomes(theta.numpy() - e)) / 2e-5
            for e in 1e-5 * np.eye(2)
        ],
        axis=1,
    )
    se = np.sqrt(np.einsum("ij,jk,ik->i", jac, cov.numpy(), jac))
    np.testing.assert_allclose(out.action_rate_std_errors.numpy(), se[:2], rtol=1e-5)
    assert out.value_std_error == pytest.approx(se[2], rel=1e-5)
    low, high = out.interval(float(out.action_rates[1]), float(out.action_rate_std_errors[1]))
    assert high - low == pytest.approx(2 * 1.959963984540054 * se[1], rel=1e-5)


def test_the_bootstrap_resamples_whole_units():
    panel = Panel.from_arrays(
        [0, 0, 1, 1, 1, 2, 2],
        [0, 1, 0, 1, 2, 0, 1],
        [0, 1, 0, 1, 2, 3, 4],
        [0, 0, 0, 1, 0, 1, 0],
        n_states=5,
        n_actions=2,
    )
    gen = torch.Generator().manual_seed(0)
    sample = resample_units(panel, gen)
    assert sample.n_units == 3
    sizes = torch.bincount(sample.unit).tolist()
    assert all(n in (2, 3) for n in sizes)  # whole units: 2, 3 or 2 rows
    draws = bootstrap_units(
        lambda p: torch.tensor([float(p.n_rows), float(p.action.sum())]),
        panel,
        n_replicates=50,
        generator=torch.Generator().manual_seed(1),
    )
    assert draws.shape == (50, 2) and torch.all(draws[:, 0] >= 6) and torch.all(draws[:, 0] <= 9)
    with pytest.raises(ValueError, match="n_replicates"):
        bootstrap_units(lambda p: torch.zeros(1), panel, n_replicates=1, generator=gen)


def test_a_bootstrap_row_joins_the_table(tmp_path):
    code, run = _run(
        tmp_path,
        "boot",
        "--set",
        "inference.bootstrap=4",
        "--set",
        "inference.methods=[hessian]",
        "--set",
        "data.n_units=60",
        "--set",
        "data.n_periods=100",
        "--set",
        "world.n_bins=90",
    )
    assert code == 0
    metrics = json.loads((run / "metrics.json").read_text())
    rows = metrics["estimates"]["estimates"]
    boot = [r for r in rows if r["method"] == "bootstrap"]
    assert len(boot) == 2 and all(r["std_error"] > 0 for r in boot), metrics["estimates"]
    # Its spread is of the order of the Hessian's standard errors (4 draws: loosely).
    hessian = {r["name"]: r["std_error"] for r in rows if r["method"] == "hessian"}
    for r in boot:
        assert 0.1 * hessian[r["name"]] < r["std_error"] < 10 * hessian[r["name"]]


def test_every_tag_of_an_estimation_run_is_documented(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    code, run = _run(tmp_path, "tags")
    assert code == 0
    acc = EventAccumulator(str(run / "tensorboard"), size_guidance={"images": 0})
    acc.Reload()
    tags = acc.Tags()
    assert "estimates/text_summary" in tags["tensors"]
    glossary = (ROOT / "docs" / "logging.md").read_text()
    names = ("theta_1", "RC")
    for tag in tags["scalars"] + tags["images"]:
        generic = tag
        for name in names:
            generic = generic.replace(f"/{name}", "/<name>").replace(f"_{name}", "_<parameter>")
        assert f"`{tag}`" in glossary or f"`{generic}`" in glossary, tag
    assert acc.Scalars("estimate/RC")[-1].value == pytest.approx(
        json.loads((run / "metrics.json").read_text())["estimate/RC"]
    )


def test_resample_draws_the_panels_units_with_the_runs_seed():
    from torch_irl.config import load_config
    from torch_irl.experiment import build

    base = ["data.path=data/bus_engine_panel.csv", "world.n_bins=90"]
    original = build(load_config(CONFIG, base)).panel
    draws = []
    for seed in (0, 1, 0):
        config = load_config(CONFIG, [*base, "data.resample=true", f"seed={seed}"])
        draws.append(build(config).panel)
    assert draws[0].n_units == original.n_units and torch.equal(draws[0].state, draws[2].state)
    assert not torch.equal(draws[0].state, draws[1].state)
    # Every drawn unit is one of the file's, whole: its rows are that unit's rows.
    by_name = {
        name: original.state[original.unit == u].tolist()
        for u, name in enumerate(original.unit_names)
    }
    for u, name in enumerate(draws[1].unit_names):
        assert draws[1].state[draws[1].unit == u].tolist() == by_name[name.split("#")[0]]
