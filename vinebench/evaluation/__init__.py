"""Evaluation against the simulator's truth: what only a simulated vine can tell.

* :mod:`vinebench.evaluation.ground_truth`: the exact plant model and the exact cuts, each with its
  acceptable window, from a vine spec (single view and fused views);
* :mod:`vinebench.evaluation.pruning_score`: estimated pruning points labelled with the spec organ they lie
  on and matched to the exact ones (precision, recall, position and orientation errors);
* :mod:`vinebench.evaluation.synthetic`: a pinhole rasterizer of vine specs (a frame and exact instance masks
  without the renderer), the test bench of the pruning stage.

The pruning stage itself (``pruning/``) never sees a spec: these modules wrap it from the outside.
"""
