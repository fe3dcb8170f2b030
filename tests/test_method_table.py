"""README's "which method" table is benchmarks/method_table.py's output on the committed
results (editing one without the other fails here), and the generator's rule is auto's."""

from pathlib import Path

import pytest
from conftest import load_benchmark

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def mt():
    return load_benchmark("method_table")


def test_readme_block_is_the_generated_table(mt):
    readme = (ROOT / "README.md").read_text()
    assert mt.readme_block(readme) == mt.block(), (
        "README.md's method table differs from the results: run `python benchmarks/method_table.py --write README.md`")


def test_check_fails_on_a_hand_edited_block(mt, tmp_path, capsys):
    text = (ROOT / "README.md").read_text().replace("| `te` |", "| `remac` |", 1)
    (tmp_path / "README.md").write_text(text)
    assert mt.main(["--check", str(tmp_path / "README.md")]) == 1
    assert "--write" in capsys.readouterr().err
    assert mt.main(["--write", str(tmp_path / "README.md")]) == 0
    assert mt.readme_block((tmp_path / "README.md").read_text()) == mt.block()


def _rows(method, by_d, h=(4,)):
    return [{"policy": "p", "task": "t", "variant": "v", "method": method, "d": d, "h": hh, "success": s}
            for d, s in by_d.items() for hh in h]


def test_rule_best_at_the_largest_d_never_0_02_below_naive(mt):
    rows = (_rows("naive", {0: 0.9, 2: 0.6, 4: 0.3})
            + _rows("bold", {0: 0.5, 2: 0.7, 4: 0.9})      # best at d = 4 but 0.4 below naive at d = 0
            + _rows("steady", {0: 0.89, 2: 0.6, 4: 0.5})   # within 0.02 everywhere
            + _rows("late", {4: 0.95})                     # only measured at d = 4: not a candidate
            + _rows("sync", {0: 0.9, 2: 0.9, 4: 0.9})      # waits for every chunk: not a candidate
            + _rows("auto", {0: 0.9, 2: 0.9, 4: 0.9})      # another method's rows under auto's name: not one
            + [{"policy": "p", "task": "t", "variant": "v", "method": "steady", "d": 4, "h": "mean",
                "success": 0.0}])                          # pooled rows are derived, ignored
    res = mt.pick(mt.settings(rows)[("p", "t", "v")])
    assert res["pick"] == "steady" and res["d"] == 4 and res["eligible"] == ["naive", "steady"]
    # nothing eligible beats naive: naive
    res = mt.pick(mt.settings(_rows("naive", {0: 0.9, 4: 0.3}) + _rows("bold", {0: 0.8, 4: 0.9}))[("p", "t", "v")])
    assert res["pick"] == "naive"
    # success at d is the mean over naive's h; a method without one of them is left out at that d
    s = mt.settings(_rows("naive", {0: 0.5, 2: 0.5}, h=(2, 4)) + _rows("a", {0: 0.6, 2: 0.8}, h=(2, 4))
                    + _rows("b", {0: 0.9, 2: 0.9}, h=(4,)))[("p", "t", "v")]
    res = mt.pick(s)
    assert res["pick"] == "a" and res["scores"]["b"] == {} and res["h"] == [2, 4]
    with pytest.raises(ValueError, match="two rows"):
        mt.settings(_rows("naive", {2: 0.5}) + _rows("naive", {2: 0.6}))
