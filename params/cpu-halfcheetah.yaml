# The halfcheetah study's profile (params/grid.yaml, section cpu-halfcheetah): params/cpu.yaml's
# values, copied (a profile cannot inherit another), with 3 episodes per evaluation where the paper
# has 1: halfcheetah's single episodes swing between about +250 and -1300.
# tests/test_study_halfcheetah.py checks that it differs from cpu.yaml in eval_episodes alone.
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
