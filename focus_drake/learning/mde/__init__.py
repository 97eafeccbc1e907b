"""The model deviation estimator (MDE): a network that predicts the dynamics model's error.

Given a state s, an action a and the dynamics model's prediction s_hat' of the next state, the
MDE predicts d = domain.distance(s_hat', s') where s' is the observed next state. The planner
rejects transitions whose predicted error exceeds the domain's d_max.

Network (pure torch, no Drake):

* voxel branch (optional, :attr:`MDEConfig.use_voxels`): a local crop around the rope centroid
  (channels environment, rope, left gripper, right gripper; :mod:`focus_drake.voxels`) through
  a 3-D CNN of non-overlapping patch convolutions (kernel = stride: 4, then 2). The crop is
  built directly in patch order (:class:`focus_drake.voxels.patches.PatchLayout`), so each
  convolution is a reshape and one matrix product with 256-long rows, which runs near the
  CPU's matmul peak (small-channel Conv3d kernels run at a few GFLOP/s here). The default crop
  (16^3 at 0.05 m, 0.8 m wide) costs about 1.5 MFLOP a sample;
* state branch: an MLP over the normalised features [centred state, action delta, centred
  predicted next state, predicted next state minus state] (the last one keeps the predicted
  motion of the reference point, which centring removes), then the previous error if the
  config reads it;
* head: an MLP over both, softplus output times a label scale (so d_hat >= 0 and starts near
  the typical label), or the same scale on a linear output (:attr:`MDEConfig.output`).

Loss: mean((d_hat - d)^2 * exp(-k d)) with k = 10 (the paper's k_MDE): large errors matter less,
as only the region below d_max must be accurate. Adam, lr 5e-4, batch 32 (the original's).

Labels come from the CURRENT dynamics model, recomputed whenever it changes (the original
kept stale labels). Two kinds: one-step (:meth:`MDEDataset.from_transitions`,
:func:`relabel`: each transition predicted from its observed state) and open-loop
(:func:`open_loop_dataset`, the original's ``make_mde_dataset(step=999)``: each episode rolled
out from its first state, the edge's start state being the prediction, with the error of that
state as the "previous error" input, :attr:`MDEConfig.previous_error_input`). A planner passes
the parent node's predicted error there (:mod:`focus_drake.planning.mde_inputs`).
:func:`calibration` compares predictions with labels (docs/online.md, "The MDE").

The package, one concept a module (import each name from its module; this file holds none):

============  ===================================================================================
module        what it holds
============  ===================================================================================
config        MDEConfig (inputs, network, crop, training, output layer), the patch levels of a
              crop size, the voxel crop spec of a domain
dataset       MDEDataset (edges, predictions, labels), one-step relabel, open-loop labels
features      the state-branch features (numpy and compiled) and the check of their inputs
network       the torch network: patch encoder, state MLP, head (MDENetwork)
sparse_layer  the first patch convolution at inference without crops (numba / numpy backends)
              and the per-scene environment table it reads
estimator     ModelDeviationEstimator: batched numpy calls, checkpoints; warm_compiled
training      the loss (mde_loss), training's first layer without dense crops, train_mde
calibration   accuracy at d_max and the calibration table of predictions against labels
============  ===================================================================================
"""
