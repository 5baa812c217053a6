# Shrunk to run a real learning experiment on 2 CPU cores in about an hour:
# the same mechanism as the paper profile, smaller networks, batches and budget.
profile: cpu
obs: pixels
steps: 50000
precision: auto
prefill: 2000
train_every: 1000
train_steps: 50
eval_every: 5000
eval_episodes: 1
batch_size: 16
batch_length: 32
deter_size: 100
stoch_size: 20
hidden_size: 100
units: 200
cnn_depth: 16
