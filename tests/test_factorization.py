"""The toy hierarchical model: eq. (1) is exact under HiP's assumptions, and refinement beats greedy."""
import matplotlib
import numpy as np
import pytest

from hip_lite import factorization as F


@pytest.fixture(scope="module")
def models():
    return {"markov": F.make_packing_model(), "llm_sees_x": F.make_packing_model(llm_sees_x=True)}


def test_tables_are_distributions(models):
    for m in models.values():
        P = F.joint(m)
        assert P.shape == (len(m.goals), len(m.observations), len(m.subgoals), len(m.videos), len(m.actions))
        assert np.all(P >= 0) and np.isclose(P.sum(), 1.0)
        assert np.allclose(F.plan_posterior(P).sum((2, 3, 4)), 1.0)


def test_chain_rule_recovers_the_joint(models):
    for m in models.values():
        P = F.joint(m)
        t_w, t_x, t_a = F.chain_rule_terms(P)
        assert np.allclose(t_w * t_x * t_a, F.plan_posterior(P), atol=1e-14)


def test_factorization_exact_when_assumptions_hold(models):
    gap = F.factorization_gap(models["markov"])
    assert gap["max_abs"] < 1e-12 and gap["kl"] < 1e-12
    assert max(F.assumption_gaps(models["markov"]).values()) < 1e-12


def test_factorization_breaks_when_llm_depends_on_x(models):
    m = models["llm_sees_x"]
    gap = F.factorization_gap(m)
    assert gap["max_abs"] > 0.1 and gap["kl"] > 0.1
    gaps = F.assumption_gaps(m)
    assert gaps["p(w|g,x) = p_theta(w|g)"] > 0.1  # only the task-planning assumption is broken
    assert gaps["p(tau_x|w,x,g) = p_phi(tau_x|w,x)"] < 1e-12
    assert gaps["p(tau_a|tau_x,w,x,g) = p_psi(tau_a|tau_x)"] < 1e-12


def test_density_ratio_restores_the_observation_conditioned_lm(models):
    for m in models.values():
        P = F.joint(m)
        t_w = F.chain_rule_terms(P)[0][..., 0, 0]
        p_theta = F.experts(P)[0]
        assert np.allclose(p_theta[:, None] * F.density_ratio(P), t_w, atol=1e-12)


def test_greedy_fails_where_joint_argmax_succeeds(models):
    m = models["markov"]
    ex = F.experts(F.joint(m))
    g, x = 0, m.observations.index("in box: mouse")
    greedy, best = F.greedy_plan(*ex, g, x), F.joint_plan(*ex, g, x)
    assert m.subgoals[greedy[0]] == "put the mouse in the box"  # the LM's favourite, already done
    assert not m.executable[(x, *greedy)]
    assert m.executable[(x, *best)]
    assert np.allclose(F.success_rate(m, F.joint_plan), 1.0)
    assert np.all(F.success_rate(m, F.greedy_plan) < 0.6)


def test_refinement_success_non_decreasing_in_M(models):
    for m in models.values():
        s = np.array([F.refinement_success(m, M) for M in range(1, 25)])
        assert np.all(np.diff(s, axis=0) >= -1e-12)
        assert np.all(s[-1] > 0.99) and np.all(s[0] < 0.7)
        # M = 1 is plain sampling from the LM: success = p_theta(feasible subgoals | g), averaged over x
        p_theta, feasible = F.experts(F.joint(m))[0], m.executable.any((2, 3))  # [G, W], [X, W]
        assert np.allclose(s[0], (m.p_x * (p_theta @ feasible.T)).sum(1))


def test_monte_carlo_matches_exact_refinement(models):
    m = models["markov"]
    rng = np.random.default_rng(0)
    for M in (1, 4):
        exact, mc = F.refinement_success(m, M), F.refinement_success_mc(m, M, rng, n=4000)
        assert np.all(np.abs(mc - exact) < 4 * np.sqrt(exact * (1 - exact) / 4000) + 1e-9)


def test_refine_plan_is_deterministic_and_executable_for_large_M(models):
    m = models["markov"]
    ex = F.experts(F.joint(m))
    plans = [F.refine_plan(np.random.default_rng(7), *ex, 0, 1, M=64) for _ in range(2)]
    assert plans[0] == plans[1] and m.executable[(1, *plans[0])]
    assert "|" in F.describe_plan(m, plans[0])


def test_subgoal_table_ranks_feasible_subgoals_first(models):
    m = models["markov"]
    rows = F.subgoal_table(m, 0, m.observations.index("in box: mouse"))
    best = max(rows, key=lambda r: r["product"])
    assert best["executable"] and not rows[0]["executable"]
    assert rows[0]["p_theta"] == max(r["p_theta"] for r in rows)


def test_overview_figure_draws():
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hip_lite.report.diagrams import hip_overview_figure

    fig = hip_overview_figure()
    texts = " ".join(t.get_text() for t in fig.axes[0].texts)
    for word in ("Task planning", "Visual planning", "Action planning", "Environment"):
        assert word in texts
    plt.close(fig)
