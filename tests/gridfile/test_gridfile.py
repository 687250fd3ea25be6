"""``rover_agent.gridfile``, the one reader of target grids: every format, every refusal, and the
paper tablet's file through the reader, the API's CSV parser, a scenario and ``rover-agent sim``."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rover_agent import gridfile
from rover_agent.api import grids
from rover_agent.gridfile import GridFileError
from rover_agent.sim import parse_scenario
from tests.tablet_grid import COLS, ROWS, write_tablet_file

REPO = Path(__file__).resolve().parents[2]
G = np.array([[0.0, 1.0, 2.0], [3.0, 4.5, 0.25]])


@pytest.fixture
def tablet(tmp_path: Path) -> tuple[Path, np.ndarray]:
    path = tmp_path / "tablet.csv"  # a .csv name on a space-separated file: the case that broke
    return path, write_tablet_file(path)


# ----------------------------------------------------------------------------- the tablet's file


def test_the_tablet_file_reads_through_the_reader_and_the_api_parser(tablet: tuple[Path, np.ndarray]) -> None:
    path, grid = tablet
    assert path.read_text().splitlines()[0].split(" ")[0].endswith("e-04")  # really the format
    got = gridfile.read_grid(path)
    assert got.shape == (ROWS, COLS)
    np.testing.assert_allclose(got, grid, rtol=1e-15)
    np.testing.assert_allclose(grids.parse_csv(path.read_text()), grid, rtol=1e-15)
    body = gridfile.read_target(path)
    assert (body["grid"]["width"], body["grid"]["height"]) == (COLS, ROWS)
    # Row 0 is north: the blob sits in the top-left quarter of the rows as read.
    r, c = np.unravel_index(np.argmax(got), got.shape)
    assert r < ROWS // 2 and c < COLS // 2


def scenario_text(grid_file: str) -> str:
    return (
        'name = "tablet"\ndescription = "the tablet grid"\nduration_s = 5\nseed = 1\n'
        "[field]\nwidth_m = 200\nheight_m = 100\n[agents]\ncount = 3\n"
        f'[target]\ngrid_csv = "{grid_file}"\n'
    )


def test_the_tablet_file_is_a_scenario_target(tablet: tuple[Path, np.ndarray]) -> None:
    path, grid = tablet
    scn = parse_scenario(scenario_text(path.name), base=path.parent)
    assert scn.target.grid is not None
    np.testing.assert_allclose(scn.target.grid, grid, rtol=1e-15)


def test_rover_agent_sim_runs_the_tablet_file(tablet: tuple[Path, np.ndarray], tmp_path: Path) -> None:
    path, grid = tablet
    toml = tmp_path / "tablet.toml"
    toml.write_text(scenario_text(path.name))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "rover_agent.cli", "sim", str(toml), "--agents", "3", "--duration", "5",
                           "--out", str(out), "--quiet"], capture_output=True, text=True, cwd=REPO, timeout=180)
    assert proc.returncode == 0, proc.stderr
    target = np.load(out / "trajectories.npz")["target"]
    assert target.shape == (ROWS, COLS)
    np.testing.assert_allclose(target / target.sum(), grid / grid.sum(), rtol=1e-9, atol=1e-15)


def test_a_bad_scenario_grid_names_the_file_and_line(tmp_path: Path) -> None:
    (tmp_path / "bad.txt").write_text("1 2 3\n4 5\n")
    with pytest.raises(Exception, match=r"target\.grid_csv: .*bad\.txt line 2: 2 values, the first row has 3"):
        parse_scenario(scenario_text("bad.txt"), base=tmp_path)
    with pytest.raises(Exception, match=r"target\.grid_csv: .*missing\.csv: cannot read it"):
        parse_scenario(scenario_text("missing.csv"), base=tmp_path)


# ----------------------------------------------------------------------------- formats


@pytest.mark.parametrize("text", [
    "0,1,2\n3,4.5,0.25\n",
    "0 1 2\n3 4.5 0.25\n",
    "0\t1\t2\n3\t4.5\t0.25\n",
    "0;1;2\n3;4.5;0.25\n",
    "# a comment\n0, 1  2 # trailing comment\n\n3 ,4.5, 2.5e-01,\n",
    "0.0e+00 1.0E+00 2.000000000000000000e+00\n3e0 4.5 25e-2\n",
])
def test_text_grids_with_any_separator(text: str, tmp_path: Path) -> None:
    np.testing.assert_array_equal(gridfile.parse_text(text), G)
    f = tmp_path / "g.dat"
    f.write_text(text)
    np.testing.assert_array_equal(gridfile.read_grid(f), G)


def test_npy_png_and_json_and_the_suffix_does_not_matter(tmp_path: Path) -> None:
    buf = io.BytesIO()
    np.save(buf, G)
    (tmp_path / "grid.bin").write_bytes(buf.getvalue())
    np.testing.assert_array_equal(gridfile.read_grid(tmp_path / "grid.bin"), G)
    np.save(tmp_path / "ints.npy", np.array([[1, 2], [3, 4]], dtype=np.int16))
    np.testing.assert_array_equal(gridfile.read_grid(tmp_path / "ints.npy"), [[1, 2], [3, 4]])

    import matplotlib.image

    img = np.zeros((4, 6))
    img[0, :] = 1.0  # the top row of the picture is white: the north edge is dense
    matplotlib.image.imsave(tmp_path / "map.png", img, cmap="gray", vmin=0, vmax=1)
    png = gridfile.read_grid(tmp_path / "map.png")
    assert png.shape == (4, 6) and np.all(png[0] > 0.99) and np.all(png[1:] < 0.01)

    body = {"grid": {"width": 3, "height": 2, "data": G.ravel().tolist()}, "team": "blue"}
    (tmp_path / "body.json").write_text(json.dumps(body))
    np.testing.assert_array_equal(gridfile.read_grid(tmp_path / "body.json"), G)
    assert gridfile.read_target(tmp_path / "body.json") == body

    drawing = {"drawing": {"width": 2, "height": 1, "attract": [1, 0]}}
    (tmp_path / "drawing.json").write_text(json.dumps(drawing))
    assert gridfile.read_target(tmp_path / "drawing.json") == drawing  # a target, taken whole
    with pytest.raises(GridFileError, match="a drawing .* not a density grid"):
        gridfile.read_grid(tmp_path / "drawing.json")
    assert gridfile.read_target(tmp_path / "map.png")["grid"]["height"] == 4
    assert gridfile.grid_body(G, "red") == {"grid": {"width": 3, "height": 2, "data": G.ravel().tolist()},
                                            "team": "red"}


# ----------------------------------------------------------------------------- refusals


@pytest.mark.parametrize(("data", "message"), [
    (b"1,2\n3\n", "line 2: 1 values, the first row has 2"),
    (b"1,x\n", "line 1: 'x' is not a number"),
    (b"1,nan\n", "row 0 column 1: NaN or infinite value"),
    (b"1 2\n3 inf\n", "row 1 column 1: NaN or infinite value"),
    (b"1,-2\n", "row 0 column 1: negative density -2"),
    (b"0 0\n0 0\n", "all zero"),
    (b"", "no grid rows"),
    (b"# only a comment\n", "no grid rows"),
    (b"1 " * 1025 + b"\n", "1025 columns exceed the cap of 1024"),
    (b"1\n" * 1025, "more than 1024 rows"),
    (b"\xff\xfe\x00garbage", "not UTF-8 text"),
    (b'{"grid": {"width": 2, "height": 1, "data": [true, false]}}', "grid.data.0: True is not a number"),
    (b'{"grid": {"width": 2, "height": 1, "data": [1, "1"]}}', "grid.data.1: '1' is not a number"),
    (b'{"grid": {"width": "2", "height": 1, "data": [1, 1]}}', "grid.width must be an integer"),
    (b'{"grid": {"width": 3, "height": 1, "data": [1, 1]}}', "grid.data has 2 values"),
    (b'{"grid": {"width": 1, "height": 1, "data": [1]', "malformed JSON"),
    (b'{"team": "blue"}', "no 'grid'"),
    (b"\x89PNG\r\n\x1a\nnot really", "not a readable PNG"),
])
def test_bad_grids_are_one_line_errors_naming_where(data: bytes, message: str, tmp_path: Path) -> None:
    f = tmp_path / "target.csv"
    f.write_bytes(data)
    with pytest.raises(GridFileError) as err:
        gridfile.read_grid(f)
    text = str(err.value)
    assert message in text and text.startswith(str(f)) and "\n" not in text, text


def test_arrays_that_are_not_densities(tmp_path: Path) -> None:
    for name, arr, message in (("cube", np.ones((2, 2, 2)), "expected a 2-D grid"),
                               ("flags", np.array([[True, False]]), "not densities"),
                               ("words", np.array([["a", "b"]]), "not densities"),
                               ("wide", np.ones((1, 2000)), "each side must be 1..1024")):
        np.save(tmp_path / f"{name}.npy", arr)
        with pytest.raises(GridFileError, match=message):
            gridfile.read_grid(tmp_path / f"{name}.npy")
    with pytest.raises(GridFileError, match="cannot read it"):
        gridfile.read_grid(tmp_path / "absent.npy")
    # GridFileError is a ValueError, so the API's existing handling turns it into a 422.
    with pytest.raises(ValueError, match="csv line 1"):
        grids.parse_csv("a b\n")
