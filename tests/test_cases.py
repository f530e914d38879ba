"""Each case script runs at its QUICK settings and writes its numbers and figure."""

from pathlib import Path

import numpy as np
import pytest

from fipy_seg.casekit import load_case

CASES = Path(__file__).resolve().parents[1] / "cases"


def load(name):
    return load_case(CASES / f"{name}.py")


@pytest.mark.parametrize("name, figure", [("chute_fig3", "fig3.png"), ("chute_fig4", "fig4.png"),
                                          ("chute_fig5", "fig5.png"), ("chute_fig6", "fig6.png"),
                                          ("chute_lognormal", "profile.png"),
                                          ("heap_tridisperse", "fig1b.png"),
                                          ("heap_bidisperse_fan2014", "deposit.png"),
                                          ("cone_tridisperse", "deposit.png"),
                                          ("cone_polydisperse", "fields.png")])
def test_case_runs_quick(tmp_path, name, figure):
    module = load(name)
    summary = module.case_main(module.run, module.DEFAULTS, module.QUICK, name, module.__doc__,
                               ["--quick", "--out", str(tmp_path)])
    assert (tmp_path / figure).stat().st_size > 10_000
    npz = sorted(tmp_path.glob("**/*.npz"))
    assert npz
    for path in npz:
        with np.load(path) as data:
            np.testing.assert_allclose(data["phi"].sum(axis=0), 1.0, atol=1e-10)
    assert summary["wall_time_s"] > 0
    assert not list(tmp_path.glob("**/*.part")) and not list(tmp_path.glob("**/*.partial"))


def test_case_rejects_unknown_parameter(tmp_path, capsys):
    module = load("chute_fig3")
    with pytest.raises(SystemExit) as exc:
        module.case_main(module.run, module.DEFAULTS, module.QUICK, "chute_fig3", module.__doc__,
                         ["--set", "gama=3", "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "unknown parameter 'gama'" in capsys.readouterr().err
