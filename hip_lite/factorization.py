"""HiP's factorization (eq. 1, Appendix A) on a discrete toy where every term is exact by enumeration.

One planning step (N = 1) of the paper's packing example: goal g, initial observation x (which
objects are already in the box), subgoal w, observation trajectory tau_x (a "video") and action
trajectory tau_a. Every table is indexed [g, x, w, tau_x, tau_a], dropping the axes it lacks.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations, permutations
from typing import Callable

import numpy as np

OBJECTS = ("mouse", "sneakers", "pepsi", "train")  # the objects of the paper's Figure 2 example
LLM_PRIOR = {  # p_theta(w | g): the LM's semantic prior over which object to pack next
    "pack all objects in the brown box": (0.40, 0.25, 0.20, 0.15),
    "pack the sneakers first, then the rest": (0.20, 0.50, 0.15, 0.15),
}
Plan = tuple[int, int, int]  # (w, tau_x, tau_a) indices


@dataclass(frozen=True)
class HierarchicalModel:
    """Ground-truth tables of p(g) p(x|g) p(w|g,x) p(tau_x|w,x,g) p(tau_a|tau_x,w,x,g)."""
    goals: tuple[str, ...]
    observations: tuple[str, ...]
    subgoals: tuple[str, ...]
    videos: tuple[str, ...]
    actions: tuple[str, ...]
    p_g: np.ndarray         # [G]
    p_x: np.ndarray         # [G, X]
    p_w: np.ndarray         # [G, X, W]
    p_tau_x: np.ndarray     # [G, X, W, Tx]
    p_tau_a: np.ndarray     # [G, X, W, Tx, Ta]
    executable: np.ndarray  # [X, W, Tx, Ta] bool: running tau_a in x really achieves subgoal w


def _visited_states(prior: np.ndarray, packed: list[set]) -> np.ndarray:
    """p(x|g): states met while packing in an order drawn from the LM prior without replacement."""
    p_x = np.zeros(len(packed))
    for order in permutations(range(len(prior))):
        p_order = np.prod([prior[o] / (1 - prior[list(order[:i])].sum()) for i, o in enumerate(order)])
        for k in range(len(prior)):  # the step at which x is observed is uniform
            p_x[packed.index(set(order[:k]))] += p_order / len(prior)
    return p_x


def make_packing_model(llm_sees_x: bool = False, eps: float = 0.05) -> HierarchicalModel:
    """The packing toy; with `llm_sees_x` the demonstrated subgoal depends on x, breaking p(w|g,x) = p(w|g)."""
    K = len(OBJECTS)
    packed = [set(c) for n in range(K) for c in combinations(range(K), n)]  # never all packed
    feasible = np.array([[w not in s for w in range(K)] for s in packed])   # [X, W]
    G, X, Tx, Ta = len(LLM_PRIOR), len(packed), K + 2, K + 1
    STILL, GLITCH, NOOP = K, K + 1, K
    prior = np.array(list(LLM_PRIOR.values()))                              # [G, W]
    p_w = np.broadcast_to(prior[:, None, :], (G, X, K)).copy()
    if llm_sees_x:  # a sensible demonstrator rarely picks an object that is already packed
        p_w *= np.where(feasible, 1.0, eps)[None]
        p_w /= p_w.sum(-1, keepdims=True)
    # p_phi(tau_x | w, x): a clear video of the object moving, or, when it is already in the box,
    # only implausible videos (nothing moves / glitches) because the subgoal cannot be shown.
    p_phi = np.zeros((X, K, Tx))
    for x in range(X):
        for w in range(K):
            if feasible[x, w]:
                p_phi[x, w, :K], p_phi[x, w, w] = 0.02, 0.85
                p_phi[x, w, STILL], p_phi[x, w, GLITCH] = 0.05, 0.04
            else:
                p_phi[x, w, STILL], p_phi[x, w, GLITCH] = 0.55, 0.45
    # p_psi(tau_a | tau_x): inverse dynamics is confident on clean videos, diffuse on implausible ones.
    p_psi = np.zeros((Tx, Ta))
    for o in range(K):
        p_psi[o, :K], p_psi[o, o], p_psi[o, NOOP] = 0.02, 0.90, 0.04
    p_psi[STILL, :K], p_psi[STILL, NOOP] = 0.175, 0.30
    p_psi[GLITCH] = 1.0 / Ta
    executable = np.zeros((X, K, Tx, Ta), dtype=bool)
    for x in range(X):
        for w in np.flatnonzero(feasible[x]):
            executable[x, w, w, w] = True  # video w shows object w moving; action w picks-places it
    return HierarchicalModel(
        goals=tuple(LLM_PRIOR),
        observations=tuple("in box: " + ("+".join(OBJECTS[o] for o in sorted(s)) or "-") for s in packed),
        subgoals=tuple(f"put the {o} in the box" for o in OBJECTS),
        videos=tuple(f"{o} moves into box" for o in OBJECTS) + ("nothing moves", "glitchy video"),
        actions=tuple(f"pick-place {o}" for o in OBJECTS) + ("no-op",),
        p_g=np.full(G, 1.0 / G), p_x=np.stack([_visited_states(p, packed) for p in prior]), p_w=p_w,
        p_tau_x=np.broadcast_to(p_phi[None], (G, X, K, Tx)).copy(),
        p_tau_a=np.broadcast_to(p_psi[None, None, None], (G, X, K, Tx, Ta)).copy(),
        executable=executable,
    )


def joint(m: HierarchicalModel) -> np.ndarray:
    """The ground-truth joint p(g, x, w, tau_x, tau_a), sampled generatively level by level."""
    return (m.p_g[:, None, None, None, None] * m.p_x[:, :, None, None, None]
            * m.p_w[..., None, None] * m.p_tau_x[..., None] * m.p_tau_a)


def _cond(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    return np.divide(num, den, out=np.zeros(np.broadcast(num, den).shape), where=den > 0)


def plan_posterior(P: np.ndarray) -> np.ndarray:
    """p_Theta(w, tau_x, tau_a | g, x), the left-hand side of eq. (1)."""
    return _cond(P, P.sum((2, 3, 4), keepdims=True))


def chain_rule_terms(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Appendix A, first line: p(w|g,x), p(tau_x|w,x,g), p(tau_a|tau_x,w,x,g), each read off the joint."""
    p_gxw, p_gxwt = P.sum((3, 4), keepdims=True), P.sum(4, keepdims=True)
    return _cond(p_gxw, P.sum((2, 3, 4), keepdims=True)), _cond(p_gxwt, p_gxw), _cond(P, p_gxwt)


def experts(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (1)'s experts, each the best fit to its own data: p_theta(w|g), p_phi(tau_x|w,x), p_psi(tau_a|tau_x)."""
    p_theta = _cond(P.sum((1, 3, 4)), P.sum((1, 2, 3, 4))[:, None])   # LM: text only, never sees x
    p_phi = _cond(P.sum((0, 4)), P.sum((0, 3, 4))[..., None])        # video model: never sees g
    p_psi = _cond(P.sum((0, 1, 2)), P.sum((0, 1, 2, 4))[:, None])    # inverse dynamics: video only
    return p_theta, p_phi, p_psi


def product_of_experts(p_theta: np.ndarray, p_phi: np.ndarray, p_psi: np.ndarray) -> np.ndarray:
    """Right-hand side of eq. (1): p_theta(w|g) p_phi(tau_x|w,x) p_psi(tau_a|tau_x), [g, x, w, tau_x, tau_a]."""
    return p_theta[:, None, :, None, None] * p_phi[None, ..., None] * p_psi[None, None, None]


def _kl(p: np.ndarray, q: np.ndarray, axis) -> np.ndarray:
    """KL(p || q); +inf where q puts no mass on something p can do (a support mismatch)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0) / q), 0.0)
    return np.sum(terms, axis=axis)


def factorization_gap(m: HierarchicalModel) -> dict[str, float]:
    """How far eq. (1) is from the chain-rule joint: max |error| and KL(p_Theta || eq. 1) averaged over p(g, x)."""
    P = joint(m)
    t_w, t_x, t_a = chain_rule_terms(P)
    p_Theta, poe = t_w * t_x * t_a, product_of_experts(*experts(P))
    kl = (P.sum((2, 3, 4)) * _kl(p_Theta, poe, axis=(2, 3, 4))).sum()
    kl = float(kl)
    return {"max_abs": float(np.abs(p_Theta - poe).max()), "kl": 0.0 if -1e-12 < kl < 0 else kl}  # round-off only


def assumption_gaps(m: HierarchicalModel) -> dict[str, float]:
    """Max |violation| of each conditional independence that turns Appendix A's first line into eq. (1)."""
    P = joint(m)
    t_w, t_x, t_a = chain_rule_terms(P)
    p_theta, p_phi, p_psi = experts(P)
    seen = [P.sum((2, 3, 4)) > 0, P.sum((3, 4)) > 0, P.sum(4) > 0]  # compare only where conditionals exist
    diffs = [t_w[..., 0, 0] - p_theta[:, None], t_x[..., 0] - p_phi[None], t_a - p_psi[None, None, None]]
    names = ["p(w|g,x) = p_theta(w|g)", "p(tau_x|w,x,g) = p_phi(tau_x|w,x)",
             "p(tau_a|tau_x,w,x,g) = p_psi(tau_a|tau_x)"]
    return {n: float(np.abs(d * s[(...,) + (None,) * (d.ndim - s.ndim)]).max()) for n, d, s in zip(names, diffs, seen)}


def density_ratio(P: np.ndarray) -> np.ndarray:
    """r(x, w, g) = p(x|w,g) / p(x|g), the ratio HiP's subgoal classifier f_phi estimates; [g, x, w]."""
    p_gxw = P.sum((3, 4))
    return _cond(_cond(p_gxw, p_gxw.sum(1, keepdims=True)),
                 _cond(p_gxw.sum(2, keepdims=True), p_gxw.sum((1, 2), keepdims=True)))


def best_downstream(p_phi: np.ndarray, p_psi: np.ndarray, x: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per subgoal w: max over (tau_x, tau_a) of p_phi(tau_x|w,x) p_psi(tau_a|tau_x), and that tau_x, tau_a."""
    down = p_phi[x][:, :, None] * p_psi[None]                      # [W, Tx, Ta]
    flat = down.reshape(len(down), -1)
    tau_x, tau_a = np.unravel_index(flat.argmax(1), down.shape[1:])
    return flat.max(1), tau_x, tau_a


def greedy_plan(p_theta, p_phi, p_psi, g: int, x: int) -> Plan:
    """Per-level argmax: w = argmax p_theta(w|g), then tau_x = argmax p_phi(.|w,x), then tau_a = argmax p_psi(.|tau_x)."""
    w = int(np.argmax(p_theta[g]))
    tau_x = int(np.argmax(p_phi[x, w]))
    return w, tau_x, int(np.argmax(p_psi[tau_x]))


def joint_plan(p_theta, p_phi, p_psi, g: int, x: int) -> Plan:
    """argmax over (w, tau_x, tau_a) of the product of experts, eq. (1)."""
    score, tau_x, tau_a = best_downstream(p_phi, p_psi, x)
    w = int(np.argmax(p_theta[g] * score))
    return w, int(tau_x[w]), int(tau_a[w])


def refine_plan(rng: np.random.Generator, p_theta, p_phi, p_psi, g: int, x: int, M: int) -> Plan:
    """Iterative refinement: draw M subgoals from p_theta(w|g), keep the best under p_theta x downstream likelihood."""
    cand = np.unique(rng.choice(p_theta.shape[1], size=M, p=p_theta[g]))
    score, tau_x, tau_a = best_downstream(p_phi, p_psi, x)
    w = int(cand[np.argmax(p_theta[g, cand] * score[cand])])
    return w, int(tau_x[w]), int(tau_a[w])


def success_rate(m: HierarchicalModel, planner: Callable[..., Plan]) -> np.ndarray:
    """P(plan executable) per goal, x ~ p(x|g), for a deterministic planner(p_theta, p_phi, p_psi, g, x)."""
    ex = experts(joint(m))
    return np.array([sum(m.p_x[g, x] * m.executable[(x, *planner(*ex, g, x))] for x in range(len(m.observations)))
                     for g in range(len(m.goals))])


def refinement_success(m: HierarchicalModel, M: int) -> np.ndarray:
    """Exact P(refine_plan's plan is executable) per goal with M candidates, x ~ p(x|g)."""
    p_theta, p_phi, p_psi = experts(joint(m))
    out = np.zeros(len(m.goals))
    for g in range(len(m.goals)):
        for x in range(len(m.observations)):
            score, tau_x, tau_a = best_downstream(p_phi, p_psi, x)
            order = np.argsort(-(p_theta[g] * score), kind="stable")  # same tie-break as refine_plan
            mass = np.concatenate([[0.0], np.cumsum(p_theta[g, order])])
            absent = np.clip(1.0 - mass, 0.0, 1.0) ** M               # P(no candidate among the top k)
            ok = m.executable[x, order, tau_x[order], tau_a[order]]
            out[g] += m.p_x[g, x] * np.sum((absent[:-1] - absent[1:]) * ok)
    return out


def refinement_success_mc(m: HierarchicalModel, M: int, rng: np.random.Generator, n: int) -> np.ndarray:
    """Monte Carlo estimate of refinement_success from n sampled (x, candidates) per goal."""
    ex = experts(joint(m))
    xs = [rng.choice(len(m.observations), size=n, p=m.p_x[g]) for g in range(len(m.goals))]
    return np.array([np.mean([m.executable[(x, *refine_plan(rng, *ex, g, x, M))] for x in xs[g]])
                     for g in range(len(m.goals))])


def subgoal_table(m: HierarchicalModel, g: int, x: int) -> list[dict]:
    """One row per subgoal: p_theta(w|g), best downstream likelihood, their product and executability."""
    p_theta, p_phi, p_psi = experts(joint(m))
    score, tau_x, tau_a = best_downstream(p_phi, p_psi, x)
    return [{"w": m.subgoals[w], "p_theta": p_theta[g, w], "downstream": score[w],
             "product": p_theta[g, w] * score[w], "tau_x": m.videos[tau_x[w]], "tau_a": m.actions[tau_a[w]],
             "executable": bool(m.executable[x, w, tau_x[w], tau_a[w]])} for w in range(len(m.subgoals))]


def describe_plan(m: HierarchicalModel, plan: Plan) -> str:
    """A readable 'w | tau_x | tau_a' string for a plan."""
    w, tau_x, tau_a = plan
    return f"{m.subgoals[w]} | {m.videos[tau_x]} | {m.actions[tau_a]}"
