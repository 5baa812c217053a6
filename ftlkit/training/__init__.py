"""Training a run: collection, replay, the training loop, the run folder and its checkpoints (floor 4,
docs/architecture.md).

    episode, replay, prefetch      episodes as .npz, the training windows, the next batch made ahead
    collect                        the tasks stepped in lockstep, each in its own process
    factory                        a run's agent, environments and seeds
    train                          evaluate, prefill, train, collect, checkpoint
    run_files                      the run folder's contract: every file's name and columns (torch-free)
    run_dir                        `RunDir`, the run folder's one writer
    provenance, board              sessions.csv (machine, code, wall time); TensorBoard events
    memory                         the memory a run needs, checked before it starts
    experiment                     the two kinds of run as single calls (the command line's, the notebooks')
    video                          videos of an evaluation episode and of the world model's open loop
"""
