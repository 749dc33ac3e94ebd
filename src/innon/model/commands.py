"""`innon model ...` commands."""

from __future__ import annotations

import json
from dataclasses import dataclass

from innon.cli import arg, command


@command("model describe")
@dataclass(frozen=True)
class ModelDescribe:
    """Print a model config's parameter count per component (built on the meta device)."""

    name: str = arg(help="config name (see `innon model list`)", positional=True)
    json: bool = arg(False, help="print JSON")

    def run(self) -> int:
        from .config import get_config
        from .describe import PI0_PUBLISHED, describe

        cfg = get_config(self.name)
        info = describe(cfg)
        ref = describe(get_config("pi0"))["total"]
        info["pi0_config_total"] = ref
        info["ratio_to_pi0_config"] = info["total"] / ref
        info["ratio_to_pi0_published_3.3B"] = info["total"] / PI0_PUBLISHED
        if self.json:
            print(json.dumps(info, indent=2))
            return 0
        width = max(len(k) for k in info["components"])
        print(f"model config {cfg.name}")
        for k, v in info["components"].items():
            print(f"  {k.ljust(width)}  {v:>15,}")
        print(f"  {'total'.ljust(width)}  {info['total']:>15,}")
        print(f"  vs the pi0 config ({ref:,}): {info['ratio_to_pi0_config']:.4f}")
        print(f"  vs pi0's published 3.3 B: {info['ratio_to_pi0_published_3.3B']:.4f}")
        return 0


@command("model list")
@dataclass(frozen=True)
class ModelList:
    """List the named model configs."""

    def run(self) -> int:
        from .config import get_config, list_configs

        for name in list_configs():
            c = get_config(name)
            print(
                f"{name}: projections={c.projections} state/action dim={c.state_dim}/{c.action_dim} "
                f"horizon={c.action_horizon} discriminator={c.discriminator.enabled}"
            )
        return 0
