"""The inner loop as a Tune trainable: one mask -> BC on D_train -> validation loss on D_val."""

from trainables.masked_bc import METRIC, VARIANTS, SearchContext, build_policy, load_policy, save_policy, train_mask

__all__ = ["METRIC", "VARIANTS", "SearchContext", "build_policy", "load_policy", "save_policy", "train_mask"]
