"""Table 1's baselines: their own models, each beside the levels of HiP it replaces.

How a baseline fits, so that it is measured exactly as HiP is:
- A planner by name (`planners.PLANNERS`): `python -m hip_lite evaluate --planner NAME` runs it through the
  same episode loop (`planners.episodes.run_episode`), on the same seeds and tasks, into the same JSON.
- Its model is a `core.release.TrainedModel` with `ci` and `full` presets, trained by
  `python -m hip_lite train NAME --env ENV` (`hip_lite.models`), released like HiP's.
- Its data is cut from the same oracle runs of the same train tasks as HiP's D_video and D_inv
  (`envs.datasets`), so every planner has the same data budget, as the paper insists.
- It reads frames, never simulator state, and reads w through the same frozen text encoder as HiP's
  video model (`core.text.SubgoalTokens` over the task level's LM).
- A goal-conditioned policy a_t ~ p(a_t | x_t, w) acts in closed loop: given the oracle's next subgoal w
  (the paper's "oracle subgoals" rows), it is queried on each new frame for its next actions for the T-1
  steps one subgoal gets (`planners.base.ClosedLoopPlan`, `planners.policies`). HiP's open-loop plans
  run as before; the loop's budget stays one attempt of T-1 steps per subgoal for every planner.

Modules: `demonstrations` (the rows (x_t, w, a_t) of the oracle's clips), `observation` (the (x_t, w) encoder the
policies share) and one module per baseline (`transformer_bc`, `gato`, `trajectory_transformer`,
`action_diffuser`). This layer sits between
the task level (whose LM it reads) and the planners (which run it).
"""
