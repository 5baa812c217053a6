# The halfcheetah study (params/grid.yaml): the cpu profile's values with 3 episodes per
# evaluation (the paper: 1), as halfcheetah's single episodes swing between about +250 and -1300.
# Copied, as a profile cannot inherit: tests/test_study_halfcheetah.py keeps it cpu.yaml's.
profile: cpu-halfcheetah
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
