"""The fipy-seg command as a shell user drives it: help, runs, exports, re-plots, exit codes."""

import re
import subprocess
import sys

import pytest

from fipy_seg.apps import cli
from fipy_seg.apps.cases import list_cases, load_case


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "fipy_seg.apps.cli", *args],
                          capture_output=True, text=True, cwd=cwd)


def test_help_list_versions():
    assert "run a case" in _cli("--help").stdout
    assert "heap_tridisperse" in _cli("list").stdout
    v = _cli("versions").stdout
    assert "solver_suite" in v and "fipy" in v


def test_list_gives_each_case_one_line_ending_in_a_whole_sentence(capsys):
    """The issue: ``fipy-seg list`` cut descriptions mid-sentence (the docstring's first
    line). Each line is now the docstring's first sentence, whole."""
    assert cli.main(["list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == len(list_cases())
    for line in lines:
        name, text = line.split(maxsplit=1)
        doc = " ".join(load_case(name).__doc__.split())
        assert text.endswith(".") and doc.startswith(text), name
        assert len(text) <= 100, name         # a summary, not a paragraph


def test_summary_sentence_keeps_abbreviations_and_joins_lines():
    doc = "Heaps of Fan et al. (2014) with S\ngiven directly. More here.\n\nDetails."
    assert cli.summary_sentence(doc) == "Heaps of Fan et al. (2014) with S given directly."


def test_accuracy_table_and_csv(tmp_path):
    out = _cli("accuracy", "--cases", "heap-3", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert "heap-3" in out.stdout and "target" in out.stdout and "met" in out.stdout
    assert (tmp_path / "accuracy.csv").read_text().startswith("case,grading,cells")


def test_run_case_help_lists_its_parameters():
    out = _cli("run", "heap_tridisperse", "--help")
    assert out.returncode == 0
    assert "feed_rate_kg_s" in out.stdout and "[kg/s]" in out.stdout and "0.0117" in out.stdout


@pytest.mark.slow
def test_run_export_plot_and_a_time_series(tmp_path):
    out = tmp_path / "heap"
    ok = _cli("run", "heap_tridisperse", "--quick", "--set", "method=transient",
              "--set", "t_end=1.0", "--set", "output_every=0.5", "--out", str(out))
    assert ok.returncode == 0, ok.stderr
    assert len(ok.stdout.strip().splitlines()) == 1
    assert (out / "heap_series.pvd").exists() and (out / "heap_series_0002.vtu").exists()
    npz = out / "heap.npz"
    assert _cli("plot", str(npz), "--out", str(tmp_path / "re.png")).returncode == 0
    assert (tmp_path / "re.png").stat().st_size > 10_000
    assert _cli("export", str(npz), "--out", str(tmp_path / "again")).returncode == 0
    assert (tmp_path / "again.pvd").exists()


@pytest.mark.parametrize("args, message", [
    (("run", "no_such_case"), "unknown case 'no_such_case'"),
    (("run", "chute_fig3", "--set", "gama=3"), "unknown parameter 'gama'"),
    (("run", "chute_fig3", "--quick", "--set", "Gamma=-1"), "Gamma must be"),
    (("run", "chute_fig3", "--set", "bins=abc"), "bins must be an integer"),
    (("sweep", "chute_lognormal", "--grid", "Gamma=abc"), "Gamma must be a number"),
    (("plot", "missing.npz"), "no saved result"),
])
def test_bad_input_exits_2_with_one_line_naming_it(tmp_path, args, message):
    bad = _cli(*args, cwd=tmp_path)
    assert bad.returncode == 2, bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert message in bad.stderr


@pytest.mark.parametrize("args, message", [
    (("run", "heap_tridisperse", "--set", "delta_m=1e9"),
     "delta_m must be in (0, 0.5] m, got 1e+09 m (flowing-layer depth delta)"),
    (("run", "cone_tridisperse", "--set", "diameters_mm=-1,2,3"),
     "diameters_mm must be a list of numbers each in (0, 100] mm, got (-1, 2, 3) mm"),
    (("run", "heap_tridisperse", "--set", "psd=missing.csv"), "psd: no sieve analysis at"),
])
def test_a_case_input_error_speaks_the_case_names_and_units(tmp_path, capsys, args, message):
    try:                    # a value is refused before the run, a file's content in it
        code = cli.main([*args, "--out", str(tmp_path)])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert "metres" not in err[0] and "diameters must" not in err[0]


def test_a_truncated_result_file_exits_2(tmp_path):
    path = tmp_path / "cut.npz"
    path.write_bytes(b"PK\x03\x04 truncated")
    bad = _cli("export", str(path))
    assert bad.returncode == 2 and "not a readable NPZ" in bad.stderr


def _saved_chute(tmp_path):
    """A quick chute result saved by the case's writer, with its figure and title."""
    from fipy_seg.apps.casekit import write_chute_outputs
    from fipy_seg.geometries.chute import solve_steady

    result = solve_steady([1.0, 2.0], [0.5, 0.5], Gamma=10.0, cells=20)
    write_chute_outputs(result, tmp_path, "fig", "the case's own title")
    return tmp_path / "fig.npz"


def test_plot_never_replaces_a_figure_unasked_and_keeps_its_title(tmp_path, monkeypatch,
                                                                   capsys):
    """The issue: ``fipy-seg plot`` overwrote the case's figure and dropped its title."""
    from fipy_seg.results import figures

    npz = _saved_chute(tmp_path)
    before = (tmp_path / "fig.png").read_bytes()
    titles = []
    save = figures.save
    monkeypatch.setattr(figures, "save", lambda fig, path: (
        titles.append(fig.get_suptitle()), save(fig, path)))
    assert cli.main(["plot", str(npz)]) == 0
    assert cli.main(["plot", str(npz)]) == 0
    out = capsys.readouterr()
    assert out.out.split() == [str(tmp_path / "fig_2.png"), str(tmp_path / "fig_3.png")]
    assert "fig.png exists and is kept (--force replaces it)" in out.err
    assert (tmp_path / "fig.png").read_bytes() == before
    assert cli.main(["plot", str(npz), "--force"]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "fig.png")
    assert titles == ["the case's own title"] * 3


def test_export_writes_every_view_of_a_layer_result(tmp_path):
    """The issue: ``fipy-seg export`` wrote only the layer's VTU; the bed, lab-frame and 3D
    views needed Python."""
    from fipy_seg import cone
    from fipy_seg.results.storage import save_result

    result = cone.solve_steady([1e-3, 2e-3], [0.5, 0.5], R=0.5, r_feed=0.03, delta=0.01,
                               Q=8.7e-4, D=1.4e-6, nr=12, nz=4, grading="uniform")
    save_result(result, tmp_path / "cone.npz")
    run = _cli("export", str(tmp_path / "cone.npz"))
    assert run.returncode == 0, run.stderr
    written = {re.sub(r"_\d{4}\.vtu$", "_NNNN.vtu", line.rsplit("/", 1)[-1])
               for line in run.stdout.split()}
    assert written == {"cone.vtu", "cone_layer_x10.vtu", "cone_bed.vtu", "cone_lab.vtu",
                       "cone_bed3d.vtu", "cone_layer3d.vtu", "cone_lab_series.pvd",
                       "cone_lab_series_NNNN.vtu"}


def test_the_parallel_python_is_looked_for_in_the_checkout():
    """mpi_python's last candidate is the checkout's .venv-mpi (scripts/setup-mpi.sh): it
    looked inside fipy_seg/ once the module had moved into fipy_seg/apps/, so the scaling
    command found no parallel Python unless FIPY_SEG_MPI_PYTHON named one."""
    from pathlib import Path

    from fipy_seg.apps.mpirun import checkout_venv_python

    root = Path(__file__).resolve().parents[1]
    assert checkout_venv_python() == root / ".venv-mpi" / "bin" / "python"
