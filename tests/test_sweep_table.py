"""tools/sweep_table.py: a seed sweep read as a calibration curve (means over the seeds) and the parameter for a target."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("sweep_table", ROOT / "tools" / "sweep_table.py")
table = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(table)


def test_crossings_of_a_polyline_are_its_linear_interpolants():
    # unsorted on purpose; a rise then a fall crosses twice, a point on the value counts once
    assert table.crossings([0.3, 0.0, 0.1], [34.0, 19.0, 26.0], 22.0) == pytest.approx([0.0 + 3.0 / 7.0 * 0.1])
    assert table.crossings([0.0, 1.0, 2.0], [0.0, 2.0, 0.0], 1.0) == pytest.approx([0.5, 1.5])
    assert table.crossings([0.0, 1.0, 2.0], [0.0, 1.0, 2.0], 1.0) == [1.0]
    assert table.crossings([0.0, 1.0], [0.0, 1.0], 5.0) == []


def test_means_over_the_seeds_and_the_target_from_the_mean_curve_and_its_standard_errors():
    rng = np.random.default_rng(0)
    angles, rows = {}, []
    for mu in ("0.2", "0.5"):
        for mur in ("0.0", "0.1", "0.3"):
            for seed in range(4):
                a = 12 + 10 * float(mu) + 50 * float(mur) + rng.normal(0.0, 1.0)
                angles.setdefault((mu, mur), []).append(a)
                rows.append({"soil_friction": mu, "soil_rolling_friction": mur, "seed": str(seed), "angle_deg": repr(a)})
    rows.append({"soil_friction": "0.5", "soil_rolling_friction": "0.1", "seed": "9", "angle_deg": ""})  # no number: left out
    merged = table.means_over(rows, "seed", ["soil_rolling_friction", "soil_friction"], ["angle_deg"])
    assert len(merged) == 6
    for r in merged:
        want = angles[(r["soil_friction"], r["soil_rolling_friction"])]
        assert r["angle_deg"] == pytest.approx(np.mean(want))
        assert r["angle_deg_sd"] == pytest.approx(np.std(want, ddof=1))
        assert r["angle_deg_sem"] == pytest.approx(np.std(want, ddof=1) / 2.0)
    assert {r["n"] for r in merged} == {4, 5}  # the trial without a number is counted, not averaged
    # the target 20 deg at mu 0.5: on the segment of mu_r 0 to 0.1 of the means, and the standard errors' range holds it
    lines = table.target_lines(merged, "soil_rolling_friction", "soil_friction", "angle_deg", 20.0)
    by = {r["soil_rolling_friction"]: r for r in merged if r["soil_friction"] == "0.5"}
    m0, m1 = by["0.0"]["angle_deg"], by["0.1"]["angle_deg"]
    x = 0.1 * (20.0 - m0) / (m1 - m0)
    line = next(s for s in lines if s.startswith("soil_friction 0.5"))
    assert f"at soil_rolling_friction {x:.3g} (" in line, line
    lo, hi = (float(v) for v in line.split("(")[1].split(" within")[0].split(" to "))
    assert lo < x < hi
    # 60 deg is beyond every mean: said so, no parameter made up
    assert all("outside the swept values" in s for s in table.target_lines(merged, "soil_rolling_friction", "soil_friction",
                                                                             "angle_deg", 60.0))  # fmt: skip
    # the trials themselves, not merged: several at one point, no curve through them
    assert "merge them with --over" in table.target_lines(rows, "soil_rolling_friction", None, "angle_deg", 22.0)[0]


def test_the_cli_refuses_a_target_it_does_not_plot(tmp_path, capsys):
    csv = tmp_path / "results.csv"
    csv.write_text("trial,folder,mu,seed,status,message,wall_s,angle_deg\na,a,0.5,0,separated,,1,20\nb,b,0.5,1,separated,,1,22\n")
    assert table.main([str(csv), "--x", "mu", "--y", "angle_deg", "--target", "angle=21", "--out", str(tmp_path / "p.png")]) == 2
    assert "must be Y=VALUE" in capsys.readouterr().err
    assert table.main([str(csv), "--x", "mu", "--y", "angle_deg", "--over", "seed", "--out", str(tmp_path / "p.png")]) == 0
    out = capsys.readouterr().out
    assert "| 0.5 | 2 | 21 | 1.414 |" in out and (tmp_path / "p.png").stat().st_size > 0
    # a third varied parameter the merge would average over: refused, not pooled
    csv.write_text("trial,folder,mu,mur,seed,status,message,wall_s,angle_deg\na,a,0.5,0,0,separated,,1,20\n"
                   "b,b,0.5,0.1,1,separated,,1,26\n")  # fmt: skip
    assert table.main([str(csv), "--x", "mu", "--y", "angle_deg", "--over", "seed", "--out", str(tmp_path / "p.png")]) == 2
    assert "also differ in ['mur']" in capsys.readouterr().err
    assert table.main([str(csv), "--x", "mu", "--series", "mur", "--y", "angle_deg", "--over", "seed", "--out", str(tmp_path / "p.png")]) == 0


def test_a_coarse_and_a_fine_sweep_read_as_one_curve(tmp_path, capsys):
    """Two results.csv of one protocol: their finished trials together, a trial both hold (the same hash) once, so the
    fine sweep's points sit between the coarse one's and a shared point is not counted twice; a parameter only one of
    them varies (or has) is refused for --over, as within one file."""
    head = "trial,folder,mu,mur,seed,status,message,wall_s,angle_deg\n"
    coarse, fine = tmp_path / "coarse.csv", tmp_path / "fine.csv"
    coarse.write_text(head + "a,a,0.5,0.0,0,separated,,1,18\nb,b,0.5,0.0,1,separated,,1,20\nc,c,0.5,0.1,0,separated,,1,26\n"
                      "d,d,0.5,0.1,1,separated,,1,24\n")  # fmt: skip
    fine.write_text(head + "e,e,0.5,0.05,0,separated,,1,23\nf,f,0.5,0.05,1,separated,,1,25\nc,c,0.5,0.1,0,separated,,1,26\n"
                    "g,g,0.5,0.2,0,failed,diverged,1,\n")  # fmt: skip
    argv = ["--x", "mur", "--y", "angle_deg", "--over", "seed", "--target", "angle_deg=21.5", "--out", str(tmp_path / "p.png")]
    assert table.main([str(coarse), str(fine), *argv]) == 0
    out = capsys.readouterr().out
    assert "| 0.05 | 2 | 24 | 1.414 |" in out and "| 0.1 | 2 | 25 | 1.414 |" in out and "| 0 | 2 | 19 | 1.414 |" in out  # c once
    assert "| 0.2 |" not in out  # the failed trial left out
    # 21.5 deg: between mu_r 0 (19) and the fine sweep's 0.05 (24), at 0.025; the coarse sweep alone says 0.0417
    assert "angle_deg 21.5 at mur 0.025 (" in out
    assert table.main([str(coarse), *argv]) == 0 and "angle_deg 21.5 at mur 0.0417 (" in capsys.readouterr().out
    other = tmp_path / "other.csv"  # a sweep of another friction: its mu would be pooled with the first's
    other.write_text("trial,folder,mu,mur,seed,status,message,wall_s,angle_deg\nh,h,0.8,0.05,0,separated,,1,24\n")
    assert table.main([str(coarse), str(other), *argv]) == 2
    assert "also differ in ['mu']" in capsys.readouterr().err
    extra = tmp_path / "extra.csv"  # a sweep that also varies a parameter the coarse one left at its default
    extra.write_text("trial,folder,mu,mur,rest,seed,status,message,wall_s,angle_deg\ni,i,0.5,0.05,0.3,0,separated,,1,24\n")
    assert table.main([str(coarse), str(extra), *argv]) == 2
    assert "also differ in ['rest']" in capsys.readouterr().err


def test_the_line_fitted_to_the_trials_and_the_parameter_it_gives_for_a_target(tmp_path, capsys):
    """--fit linear: the coefficients and their standard errors are scipy's linregress's; their covariance is
    -mean(x) se_b^2; at the target the line takes at mean(x) the delta-method error is the mean's, s / sqrt(n) / |b|."""
    from scipy import stats

    rng = np.random.default_rng(1)
    x = np.repeat([0.0, 0.05, 0.1, 0.2, 0.3], 4)
    y = 19.0 + 43.0 * x + rng.normal(0.0, 2.0, x.size)
    fit = table.linear_fit(x.tolist(), y.tolist())
    ref = stats.linregress(x, y)
    assert fit["a"] == pytest.approx(ref.intercept, rel=1e-12) and fit["b"] == pytest.approx(ref.slope, rel=1e-12)
    assert fit["se_a"] == pytest.approx(ref.intercept_stderr, rel=1e-9) and fit["se_b"] == pytest.approx(ref.stderr, rel=1e-9)
    assert fit["cov_ab"] == pytest.approx(-x.mean() * ref.stderr**2, rel=1e-9) and fit["n"] == 20
    at, se = table.fit_target(fit, fit["a"] + fit["b"] * x.mean())
    assert at == pytest.approx(x.mean(), rel=1e-12) and se == pytest.approx(fit["resid_sd"] / np.sqrt(20) / abs(fit["b"]), rel=1e-9)
    with pytest.raises(ValueError, match="2 or more values of x"):
        table.linear_fit([0.1, 0.1, 0.1], [1.0, 2.0, 3.0])
    csv = tmp_path / "results.csv"
    csv.write_text("trial,folder,mur,seed,status,message,wall_s,angle_deg\n"
                   + "".join(f"t{i},t{i},{a!r},{i % 4},separated,,1,{b!r}\n" for i, (a, b) in enumerate(zip(x.tolist(), y.tolist()))))  # fmt: skip
    want = (22.0 - ref.intercept) / ref.slope
    assert table.main([str(csv), "--x", "mur", "--y", "angle_deg", "--over", "seed", "--fit", "linear", "--target", "angle_deg=22",
                       "--target", "angle_deg=60", "--out", str(tmp_path / "p.png")]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert f"angle_deg 22 on the line at mur {want:.3g} +- " in out and "over 20 trials" in out
    assert "angle_deg 60 on the line at mur" in out and "an extrapolation" in out
