"""The inner loop as a Tune trainable: one mask -> BC on D_train -> validation loss on D_val.

The package imports `trainables.masked_bc` (torch, the policy, the losses) on first use, not on import:
Tune unpickles `train_mask` in every actor it starts, and it starts actors it then stops unused (it keeps
an idle actor only while a trial is pending for it). Such an actor costs a process start, not torch's
import: about 3 s of a core per actor on a laptop.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from mil_tune.lazy import lazy_exports

if TYPE_CHECKING:
    from trainables.masked_bc import (
                                      METRIC,
                                      VARIANTS,
                                      SearchContext,
                                      Trained,
                                      build_policy,
                                      load_policy,
                                      save_policy,
                                      train_one,
    )

def train_mask(config: dict[str, Any], context: SearchContext) -> None:
    """Tune function trainable (`trainables.masked_bc.train_mask`), imported when a trial starts."""
    from trainables.masked_bc import train_mask as run

    run(config, context)


__all__ = ["METRIC", "VARIANTS", "SearchContext", "Trained", "build_policy", "load_policy", "save_policy",
           "train_mask", "train_one"]
# train_mask is defined here; the rest come from masked_bc
__getattr__ = lazy_exports(__name__, dict.fromkeys(set(__all__) - {"train_mask"}, "trainables.masked_bc"))
