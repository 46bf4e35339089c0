"""The simulator side: robot, camera, domains, oracle, and the datasets cut from its executions; domains by name."""
from hip_lite.envs.base import SPLITS, Domain, TabletopEnv, check_split
from hip_lite.envs.kitchen_tasks import KitchenTasks
from hip_lite.envs.object_arrange import ObjectArrange
from hip_lite.envs.paint_block import PaintBlock

DOMAINS: dict[str, Domain] = {d.name: d for d in (PaintBlock(), ObjectArrange(), KitchenTasks())}


def get_domain(name: str) -> Domain:
    """The domain called `name`; raises ValueError listing the valid names."""
    if name not in DOMAINS:
        raise ValueError(f"unknown env {name!r}; valid envs: {', '.join(DOMAINS)}")
    return DOMAINS[name]


__all__ = ["DOMAINS", "SPLITS", "Domain", "TabletopEnv", "check_split", "get_domain"]
