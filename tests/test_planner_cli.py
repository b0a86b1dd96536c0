"""``pneurob plan`` and the map loaders."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pneurob.agents.planner.maps import MapError, load_map, parse_movingai, rasterise_scenario
from pneurob.agents.planner.paths import astar_length
from pneurob.cli.main import main
from pneurob.sim.scenario import load_scenario

MAPS = Path(__file__).parent / "data" / "maps"  # SOURCE.md there: origin and licence


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(["plan", *(str(a) for a in argv)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_readme_example_reaches_the_goal_cell(capsys):
    """README: ``pneurob plan random-32-32-10.map --start 1,1 --goal 30,30``: a cell path by
    default, and "reached" means its last cell is the goal cell (not 11 cells short)."""
    code, out, err = run(capsys, MAPS / "random-32-32-10.map", "--start", "1,1", "--goal",
                         "30,30")
    assert code == 0 and out.startswith("reached:"), (out, err)
    code, out, _ = run(capsys, MAPS / "random-32-32-10.map", "--start", "1,1", "--goal",
                       "30,30", "--json")
    res = json.loads(out)
    assert res["reached"] is True and res["path"][-1] == [30.0, 30.0]
    blocked = load_map(MAPS / "random-32-32-10.map")
    steps = np.diff(np.array(res["path"]), axis=0)
    assert np.abs(steps).max() <= 1  # neighbouring cells, never through a wall
    assert all(not blocked[int(y), int(x)] for x, y in res["path"])


def test_a_huge_map_is_refused_by_the_size_guard_in_one_line(capsys, tmp_path):
    big = tmp_path / "big.png"
    assert cv2.imwrite(str(big), np.full((4000, 4000), 255, np.uint8))
    code, out, err = run(capsys, big, "--start", "1,1", "--goal", "3998,3998")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and out == ""
    assert "4002 x 4002 = 16,016,004 cells exceeds the limit of 8,388,608 cells (--max-cells)" in lines[0]
    assert "MB" in lines[0]
    # the scaled size counts: a small map blown up by --scale, and a lower --max-cells
    code, _, err = run(capsys, MAPS / "empty-32-32.map", "--start", "1,1", "--goal", "3,3",
                       "--max-cells", "1000")
    assert code == 2 and "1,156 cells exceeds the limit of 1,000 cells" in err


def test_grid_path_json_on_a_shared_map(capsys):
    code, out, _ = run(capsys, MAPS / "random-32-32-10.map", "--start", "0,0", "--goal", "31,31",
                       "--grid-path", "--json")
    assert code == 0
    res = json.loads(out)
    assert res["reached"] is True and res["solve_ms"] > 0
    assert res["path"][0] == [0.0, 0.0] and res["path"][-1] == [31.0, 31.0]
    blocked = load_map(MAPS / "random-32-32-10.map")
    for x, y in res["path"]:
        assert not blocked[int(y), int(x)]
    goal = np.zeros_like(blocked)
    goal[31, 31] = True
    shortest = astar_length(blocked, (0, 0), goal)
    assert shortest <= res["length"] < 1.5 * shortest


def test_discrete_moves_and_png(capsys, tmp_path):
    png = tmp_path / "field.png"
    code, out, _ = run(capsys, MAPS / "empty-32-32.map", "--start", "2,2", "--goal", "25,20",
                       "--moves", "--out", png, "--json")
    res = json.loads(out)
    assert code == 0 and res["reached"] and res["moves"] and res["scale"] == 12
    assert set(res["moves"]) <= {"forward", "backward", "left", "right"}
    end = np.array(res["path"][-1])
    assert np.hypot(*(end - (25, 20))) <= 0.5  # inside the goal's map cell
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] >= 128


def test_image_map_input(capsys, tmp_path):
    img = np.full((60, 80), 255, np.uint8)
    img[0:45, 40:43] = 0  # a dark wall with a gap at the bottom
    path = tmp_path / "room.png"
    cv2.imwrite(str(path), img)
    code, out, _ = run(capsys, path, "--start", "10,10", "--goal", "70,10", "--grid-path",
                       "--json")
    res = json.loads(out)
    assert code == 0 and res["reached"]
    assert max(y for _, y in res["path"]) >= 45  # went round the wall's end


def test_human_output(capsys):
    code, out, _ = run(capsys, MAPS / "lak105d.map", "--start", "0,0", "--goal", "8,2",
                       "--grid-path")
    assert code == 0 and "path length" in out and "ms" in out


def test_bad_requests_exit_nonzero_with_a_message(capsys, tmp_path):
    m = MAPS / "random-32-32-10.map"
    code, _, err = run(capsys, m, "--start", "7,0", "--goal", "31,31")
    assert code == 2 and "blocked" in err
    code, _, err = run(capsys, m, "--start", "40,0", "--goal", "31,31")
    assert code == 2 and "outside" in err
    boxed = tmp_path / "boxed.map"
    boxed.write_text("type octile\nheight 5\nwidth 5\nmap\n.....\n.@@@.\n.@.@.\n.@@@.\n.....\n")
    code, _, err = run(capsys, boxed, "--start", "0,0", "--goal", "2,2", "--json")
    assert code == 1 and "no path" in err
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    code, _, err = run(capsys, text, "--start", "0,0", "--goal", "1,1")
    assert code == 2 and "neither" in err
    code, _, err = run(capsys, tmp_path / "missing.map", "--start", "0,0", "--goal", "1,1")
    assert code == 2 and "no such file" in err
    junk = tmp_path / "junk.map"
    junk.write_bytes(b"\x89PNG\x00\xff\xfe")
    code, _, err = run(capsys, junk, "--start", "0,0", "--goal", "1,1")
    assert code == 2


def test_movingai_parser_rejects_broken_files():
    with pytest.raises(MapError, match="rows"):
        parse_movingai("type octile\nheight 3\nwidth 2\nmap\n..\n..\n")
    with pytest.raises(MapError, match="terrain"):
        parse_movingai("type octile\nheight 1\nwidth 2\nmap\n.x\n")
    with pytest.raises(MapError, match="height"):
        parse_movingai("type octile\nmap\n..\n")
    ok = parse_movingai("height 1\nwidth 3\nmap\n.@T\n")  # 128x72.map has no type line
    assert ok.tolist() == [[False, True, True]]


def test_pneurob_dispatches_plan_with_the_common_options():
    from pneurob.agents.planner import cli
    from pneurob.cli.main import build_parser

    args = build_parser().parse_args(["plan", "x.map", "--start", "1,2", "--goal", "3,4",
                                      "--config", "c.toml"])
    assert args.handler is cli.run and args.start == (1.0, 2.0) and args.config == "c.toml"


def test_thesis_room_rasterises_with_its_doorway():
    scn = load_scenario("thesis-room")
    b = rasterise_scenario(scn, 0.02)
    assert b.shape == (250, 250)
    col = int(2.6 / 0.02)
    assert b[50, col] and b[200, col] and not b[125, col]  # doorway at y 2.25..2.75
