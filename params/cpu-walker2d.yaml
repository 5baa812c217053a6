# The walker2d study (params/grid.yaml, issue 41): the cpu profile's values with 3 episodes per
# evaluation (the paper: 1), as the halfcheetah study had: a source's halfcheetah gate and the
# targets' paired comparisons average 3 episodes a point. Copied, as a profile cannot inherit:
# tests/test_study_walker2d.py keeps it cpu.yaml's but for the name and eval_episodes.
profile: cpu-walker2d
obs: pixels
steps: 50000
precision: auto
prefill: 2000
train_every: 1000
train_steps: 50
eval_every: 5000
eval_episodes: 3
batch_size: 16
batch_length: 32
deter_size: 100
stoch_size: 20
hidden_size: 100
units: 200
cnn_depth: 16
