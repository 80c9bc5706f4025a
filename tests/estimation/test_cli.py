"""``talus estimate`` end to end through server.cli.main."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimation.profile import FrictionParams, GravityParams, Profile
from server.cli.main import main
from sessions.recording_csv import format_columns
from tests.estimation.plant_helpers import simulate

PROFILE = Profile(inertia_kg_m2=0.0281, damping_nm_s_per_rad=0.761, stiffness_nm_per_rad=1.2,
                  gravity=GravityParams(0.272, 0.047),
                  friction=FrictionParams(0.388, 0.376, 0.61, 0.05))
N = 6000


@pytest.fixture(scope="module")
def columns():
    s = simulate(PROFILE, N * 5e-4, kv=60.0, k_spring=20.0, noise_std=(1.5e-4, 0.01, 0.05),
                 substeps=5, friction="stick-slip", seed=2)
    return {"t_s": s["t_s"], "theta_rad": s["theta_rad"],
            "theta_dot_rad_s": s["theta_dot_rad_s"], "tau_robot_nm": s["tau_robot_nm"],
            "tau_ext_nm": s["tau_ankle_nm"],
            "phase": np.where(s["t_s"] < 1.5, "passive", "active-1").astype(object)}


def _write(path, columns):
    path.write_text("".join(format_columns(columns)))
    return path


@pytest.fixture()
def files(tmp_path, columns):
    rec = _write(tmp_path / "rec.csv", columns)
    prof = tmp_path / "p.json"
    prof.write_text(PROFILE.to_json())
    return rec, prof, tmp_path / "out" / "est.csv"


def _read_csv(path):
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    data = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    return header, data


@pytest.mark.parametrize("name,std", [("kalman", True), ("momentum", False),
                                      ("kalman-momentum", True)])
def test_estimate_writes_columns_and_json(files, columns, capsys, name, std):
    rec, prof, out = files
    code = main(["estimate", str(rec), "--profile", str(prof), "--estimator", name,
                 "-o", str(out), "--json"])
    assert code == 0
    header, data = _read_csv(out)
    expected = ["t_s", "tau_ankle_nm", "tau_passive_nm", "tau_active_nm"]
    bands = ["tau_ankle_lo_nm", "tau_ankle_hi_nm", "held", "tau_ankle_min_nm",
             "tau_ankle_max_nm", "tau_passive_lo_nm", "tau_passive_hi_nm", "tau_active_lo_nm",
             "tau_active_hi_nm"]
    assert header == expected + (["tau_ankle_std_nm"] if std else []) + bands
    assert data.shape[0] == N
    col = {h: data[:, i] for i, h in enumerate(header)}
    # the point inside its 95 % interval, the flag 0/1, the split's bands around the split
    assert np.all(col["tau_ankle_lo_nm"] <= col["tau_ankle_nm"] + 1e-9)
    assert np.all(col["tau_ankle_nm"] <= col["tau_ankle_hi_nm"] + 1e-9)
    assert set(np.unique(col["held"])) <= {0.0, 1.0}
    # the interval inside the proven band
    assert np.all(col["tau_ankle_min_nm"] <= col["tau_ankle_lo_nm"] + 1e-9)
    assert np.all(col["tau_ankle_hi_nm"] <= col["tau_ankle_max_nm"] + 1e-9)
    for part in ("passive", "active"):
        assert np.all(col[f"tau_{part}_lo_nm"] <= col[f"tau_{part}_nm"] + 1e-9)
        assert np.all(col[f"tau_{part}_nm"] <= col[f"tau_{part}_hi_nm"] + 1e-9)
    np.testing.assert_allclose(data[:, 0], columns["t_s"], atol=1e-9)
    # passive = -K_ankle * theta, active = the rest (docs/design.md)
    np.testing.assert_allclose(data[:, 2], -1.2 * columns["theta_rad"], rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(data[:, 1], data[:, 2] + data[:, 3], rtol=1e-8, atol=1e-8)
    captured = capsys.readouterr()
    assert f"talus estimate: wrote {out} ({N} samples, {name})" in captured.err
    summary = json.loads(captured.out)
    assert summary["estimator"] == name
    assert summary["reference"] == "tau_ext_nm"
    assert summary["n_samples"] == N
    assert [p["phase"] for p in summary["phases"]] == ["passive", "active-1"]
    for p in summary["phases"] + [summary["overall"]]:
        assert p["rmse_nm"] is not None and p["rmse_nm"] >= 0.0
        assert 0.0 <= p["observable_share"] <= 1.0
        assert 0.0 <= p["interval_coverage"] <= 1.0
        assert {"e_percent", "lag_s", "peak_active_nm", "rom_rad"} <= set(p)
    if name == "kalman":
        assert summary["phases"][1]["rmse_nm"] < 0.15


def test_param_override_changes_the_estimate(files, capsys):
    rec, prof, out = files
    assert main(["estimate", str(rec), "--profile", str(prof), "--estimator", "momentum",
                 "-o", str(out), "--param", "k_i=0.85", "--json"]) == 0
    slow = json.loads(capsys.readouterr().out)
    assert slow["params"]["k_i"] == 0.85
    _, data_slow = _read_csv(out)
    assert main(["estimate", str(rec), "--profile", str(prof), "--estimator", "momentum",
                 "-o", str(out)]) == 0
    _, data_fast = _read_csv(out)
    assert not np.allclose(data_slow[:, 1], data_fast[:, 1])
    assert slow["overall"]["lag_s"] > 0.3   # atan(w/0.85)/w = 0.69 s at 0.25 Hz


def _broken(columns, kind):
    text = "".join(format_columns(columns)).splitlines()
    header = text[0].split(",")
    col = {name: i for i, name in enumerate(header)}
    if kind == "missing column":
        keep = [i for i, h in enumerate(header) if h != "tau_robot_nm"]
        return ["\n".join(",".join(line.split(",")[i] for i in keep) for line in text)
                + "\n", "row 1", "tau_robot_nm"]
    rows = [line.split(",") for line in text]
    if kind == "text in number":
        rows[41][col["theta_rad"]] = "abc"
        where = ("row 42", "theta_rad")
    elif kind == "NaN row":
        rows[100] = ["nan"] * len(header)
        rows[100][col["t_s"]] = "%.10g" % (99 * 5e-4)
        where = ("row 101", "theta_rad")
    elif kind == "unsorted time":
        rows[200][col["t_s"]], rows[201][col["t_s"]] = rows[201][col["t_s"]], \
            rows[200][col["t_s"]]
        where = ("row 202", "t_s")
    elif kind == "wrong rate":
        for r in rows[1:]:
            r[col["t_s"]] = "%.10g" % (2 * float(r[col["t_s"]]))
        where = ("sample rate", "t_s")
    else:  # pragma: no cover
        raise AssertionError(kind)
    return ["\n".join(",".join(r) for r in rows) + "\n", *where]


@pytest.mark.parametrize("kind", ["missing column", "text in number", "NaN row",
                                  "unsorted time", "wrong rate"])
def test_broken_csv_is_refused(tmp_path, columns, capsys, kind):
    text, where, column = _broken(columns, kind)
    rec = tmp_path / "bad.csv"
    rec.write_text(text)
    prof = tmp_path / "p.json"
    prof.write_text(PROFILE.to_json())
    out = tmp_path / "est.csv"
    code = main(["estimate", str(rec), "--profile", str(prof), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("talus estimate: error:") and err.count("\n") == 1
    assert where in err and repr(column) in err
    assert not out.exists()
    assert not any(p.name.startswith(".est.csv") for p in tmp_path.iterdir())


def test_broken_profile_and_params_are_refused(files, capsys):
    rec, prof, out = files
    prof.write_text(json.dumps({**PROFILE.to_dict(), "inertia_kg_m2": -1}))
    assert main(["estimate", str(rec), "--profile", str(prof), "-o", str(out)]) == 2
    assert "inertia_kg_m2" in capsys.readouterr().err
    prof.write_text(PROFILE.to_json())
    assert main(["estimate", str(rec), "--profile", str(prof), "-o", str(out),
                 "--param", "q_tau=nan"]) == 2
    assert "'q_tau' must be finite" in capsys.readouterr().err
    assert main(["estimate", str(rec), "--profile", str(prof), "-o", str(out),
                 "--estimator", "ekf"]) == 2
    assert "unknown estimator 'ekf'" in capsys.readouterr().err
    assert not out.exists()


def test_bench_json_structure(capsys):
    """``talus bench --json`` rows (figures are printed, never asserted)."""
    assert main(["bench", "--json", "--samples", "2000", "--estimator", "kalman",
                 "--estimator", "momentum"]) == 0
    rows = json.loads(capsys.readouterr().out)
    keys = {"estimator", "mode", "us_per_sample", "samples_per_s", "filterpy_us_per_sample"}
    assert [(r["estimator"], r["mode"], r.get("frame_samples")) for r in rows] == [
        (name, mode, fs) for name in ("kalman", "momentum")
        for mode, fs in (("streaming", 1), ("streaming", 20), ("streaming", 100),
                         ("batch", None))]
    for r in rows:
        assert keys <= set(r)
        assert r["us_per_sample"] > 0 and r["samples_per_s"] > 0
        assert (r["filterpy_us_per_sample"] is None) == (r["estimator"] == "momentum")
    assert main(["bench", "--estimator", "ekf"]) == 2
