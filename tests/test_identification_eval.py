"""A coarse run of the shipped identification evaluation: right, honest, never confidently wrong."""
from evaluations.eval_identification import run


def test_asymmetric_layout_always_identified_without_clutter():
    counts, wrong = run("robot-at-factory-lite-asym5", "simtwo", step=0.25, headings=6, n_clutter=0, seed=4)
    assert counts["correct"] == sum(counts.values()) > 100


def test_symmetric_layout_always_ambiguous_and_clutter_never_wrong():
    counts, _ = run("robot-at-factory-lite", "simtwo", step=0.25, headings=6, n_clutter=0, seed=4)
    assert counts["ambiguous"] == sum(counts.values())
    for name in ("robot-at-factory-lite-asym5", "robot-at-factory-lite"):
        counts, wrong = run(name, "simtwo", step=0.25, headings=6, n_clutter=8, seed=5)
        assert counts["wrong"] == 0, wrong[:3]
        assert sum(counts.values()) > 30
