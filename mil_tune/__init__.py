"""mil_tune: Masked Imitation Learning as a Ray Tune search.

Data flows tasks -> data -> policy -> trainables (inner loop, BC) -> searchers (outer loop, the mask) -> run.
"""

__version__ = "0.1.0"
