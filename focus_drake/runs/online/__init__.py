"""The FOCUS online-learning loop (paper Sec. III-C) and its baselines.

One run = ``iterations`` x ``episodes_per_iteration`` episodes in the target scene. An episode
resets the scene to a task's start, then plans (kinodynamic RRT over the learned dynamics,
constrained by the MDE) and executes the plan open loop, repeatedly, until the goal is reached
or its attempt/time limit runs out; when no plan reaches the goal the plan ending closest to it
is executed. After each iteration's episodes the dynamics model is fine-tuned with the method's
loss on ALL target data so far (starting from the previous iteration's model), the MDE's labels
are recomputed with the new model and the MDE is fine-tuned (trained from scratch after the
first iteration; iteration 0 plans without an MDE since there is no target data yet).

Methods: ``focus`` (FOCUS loss + MDE), ``all_data`` (unweighted fine-tuning + MDE) and
``all_data_no_mde`` (unweighted fine-tuning, no MDE in planning).

Run folder (everything needed to regenerate or resume the run)::

    config.json                 every hyperparameter (OnlineConfig) + package versions
    data/traj_NNNNNN.npz        episode N's executed transitions (focus_drake.data format) with
                                per-transition planned_next, model_next, plan_error, attempt
    plans/plans_NNNNNN.npz      episode N's plans: trees (reference points, parents, MDE errors),
                                actions, predicted states (focus_drake.runs.plan_records; for replays)
    episodes/episode_NNNNNN.json  episode N's metrics (written after its data: marks it done)
    models/dynamics_III.pt, models/mde_III.pt   the models after iteration III's fine-tuning
    iterations/iteration_III.json  fine-tuning metrics (losses, weights, fraction < gamma, MDE)
    metrics.csv, iterations.csv, report.txt

Crash safety: every file is written atomically, an episode counts once its json exists, so
after a kill -9 anywhere ``resume=True`` redoes at most the interrupted episode (or
fine-tuning) with the same random stream and models, producing the same data as an
uninterrupted run (episode N always uses the random generator ``[seed, N]``). The temporary
files of a write cut short are removed when the run resumes (it holds the run's lock).

Asynchronous fine-tuning (``async_finetune``): iteration i's fine-tuning runs in a background
process while iteration i+1's episodes run with the models of iteration i-1 (the most recent
finished ones), as the paper suggests; the result is deterministic too.

The package (import each name from its module; this file holds no names):

=============  ==================================================================================
module         what it holds
=============  ==================================================================================
config         OnlineConfig (every hyperparameter, saved as config.json), the methods
episode        one episode (plan, execute open or closed loop, replan); the models and loading
run_folder     where each file of a run lives; reading config, episodes and models back
records        a run's JSON records read back checked (UTF-8, an object, the fields' types)
finetune       fine-tuning after an iteration (a plain function: a background process runs it)
workers        parallel episodes in worker processes (the same data for any number)
loop           OnlineRun: the loop, resume after a crash, asynchronous fine-tuning
evaluate       evaluation of the frozen models of every iteration
=============  ==================================================================================
"""
