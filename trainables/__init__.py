"""The inner loop as a Tune trainable: one mask -> BC on D_train -> validation loss on D_val."""

from trainables.masked_bc import (
                                  METRIC,
                                  VARIANTS,
                                  SearchContext,
                                  Trained,
                                  build_policy,
                                  load_policy,
                                  save_policy,
                                  train_mask,
                                  train_one,
)

__all__ = ["METRIC", "VARIANTS", "SearchContext", "Trained", "build_policy", "load_policy", "save_policy",
           "train_mask", "train_one"]
