num_threads: 1
float32_matmul_precision: highest
dry_run: false
seed: 2
torch_use_deterministic_algorithms: false
torch_backends_cudnn_benchmark: true
torch_backends_cudnn_deterministic: false
cublas_workspace_config: null
exp_name: dreamer_v1_ftlkit/HalfCheetah-v0
run_name: sheeprl
root_dir: peer_halfcheetah_s2
log_root: outputs/parity
algo:
  name: dreamer_v1
  total_steps: 25000
  per_rank_batch_size: 16
  run_test: false
  cnn_keys:
    encoder:
    - rgb
    decoder:
    - rgb
  mlp_keys:
    encoder: []
    decoder: []
  world_model:
    optimizer:
      _target_: torch.optim.Adam
      lr: 0.0006
      eps: 1.0e-07
      weight_decay: 0
      betas:
      - 0.9
      - 0.999
    stochastic_size: 20
    kl_free_nats: 3.0
    kl_regularizer: 1.0
    min_std: 0.1
    use_continues: false
    continue_scale_factor: 10.0
    clip_gradients: 100.0
    encoder:
      cnn_channels_multiplier: 16
      cnn_act: torch.nn.ReLU
      dense_act: torch.nn.ELU
      mlp_layers: 4
      dense_units: 200
    recurrent_model:
      recurrent_state_size: 100
      dense_units: 200
      dense_act: torch.nn.ELU
    transition_model:
      hidden_size: 100
      dense_act: torch.nn.ELU
    representation_model:
      hidden_size: 100
      dense_act: torch.nn.ELU
    observation_model:
      cnn_channels_multiplier: 16
      cnn_act: torch.nn.ReLU
      dense_act: torch.nn.ELU
      mlp_layers: 4
      dense_units: 200
    reward_model:
      dense_act: torch.nn.ELU
      mlp_layers: 2
      dense_units: 200
    discount_model:
      learnable: true
      dense_act: torch.nn.ELU
      mlp_layers: 3
      dense_units: 200
  actor:
    optimizer:
      _target_: torch.optim.Adam
      lr: 8.0e-05
      eps: 1.0e-07
      weight_decay: 0
      betas:
      - 0.9
      - 0.999
    cls: sheeprl.algos.dreamer_v1.agent.Actor
    min_std: 0.0001
    init_std: 5.0
    dense_act: torch.nn.ELU
    mlp_layers: 4
    dense_units: 200
    clip_gradients: 100.0
    expl_amount: 0.3
    expl_min: 0
    expl_decay: 0
  critic:
    optimizer:
      _target_: torch.optim.Adam
      lr: 8.0e-05
      eps: 1.0e-07
      weight_decay: 0
      betas:
      - 0.9
      - 0.999
    dense_act: torch.nn.ELU
    mlp_layers: 3
    dense_units: 200
    clip_gradients: 100.0
  gamma: 0.99
  lmbda: 0.95
  horizon: 15
  normalize_actions: true
  replay_ratio: 0.1
  learning_starts: 1000
  per_rank_pretrain_steps: 0
  per_rank_sequence_length: 32
  compile:
    enabled: false
    mode: reduce-overhead
    player: true
  dense_units: 200
  mlp_layers: 4
  dense_act: torch.nn.ELU
  cnn_act: torch.nn.ReLU
buffer:
  size: 25000
  memmap: false
  memmap_dir: null
  validate_args: false
  from_numpy: false
  checkpoint: false
  online: false
checkpoint:
  every: 2500
  resume_from: null
  save_last: true
  keep_last: null
  memmap_buffer: reference
distribution:
  validate_args: false
  type: auto
env:
  id: ftlkit/HalfCheetah-v0
  num_envs: 1
  frame_stack: 1
  sync_env: true
  screen_size: 64
  action_repeat: 1
  grayscale: false
  clip_rewards: false
  capture_video: false
  frame_stack_dilation: 1
  actions_as_observation:
    num_stack: -1
    noop: You MUST define the NOOP
    dilation: 1
  max_episode_steps: null
  reward_as_observation: false
  wrapper:
    _target_: gymnasium.make
    id: ftlkit.envs:ftlkit/HalfCheetah-v0
    render_mode: rgb_array
    image_size: 64
    action_repeat: 2
    time_limit: 1000
  mask_velocities: false
fabric:
  _target_: lightning.fabric.Fabric
  devices: 1
  num_nodes: 1
  strategy: auto
  accelerator: cpu
  precision: 32-true
  callbacks:
  - _target_: sheeprl.utils.callback.CheckpointCallback
    keep_last: null
    memmap_buffer: reference
metric:
  log_every: 2500
  disable_timer: false
  log_level: 1
  sync_on_compute: false
  aggregator:
    _target_: sheeprl.utils.metric.MetricAggregator
    raise_on_missing: false
    metrics:
      Rewards/rew_avg:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      Game/ep_len_avg:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      Loss/world_model_loss:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      Loss/value_loss:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      Loss/policy_loss:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      Loss/observation_loss:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      Loss/reward_loss:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      Loss/state_loss:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      Loss/continue_loss:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      State/post_entropy:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      State/prior_entropy:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      State/kl:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      Params/exploration_amount:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      Grads/world_model:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      Grads/actor:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
      Grads/critic:
        _target_: torchmetrics.MeanMetric
        sync_on_compute: false
  logger:
    _target_: lightning.fabric.loggers.TensorBoardLogger
    name: sheeprl
    root_dir: outputs/parity/peer_halfcheetah_s2
    version: null
    default_hp_metric: true
    prefix: ''
    sub_dir: null
model_manager:
  disabled: true
  models:
    world_model:
      model_name: dreamer_v1_ftlkit/HalfCheetah-v0_world_model
      description: DreamerV1 World Model used in ftlkit/HalfCheetah-v0 Environment
      tags: {}
    actor:
      model_name: dreamer_v1_ftlkit/HalfCheetah-v0_actor
      description: DreamerV1 Actor used in ftlkit/HalfCheetah-v0 Environment
      tags: {}
    critic:
      model_name: dreamer_v1_ftlkit/HalfCheetah-v0_critic
      description: DreamerV1 Critic used in ftlkit/HalfCheetah-v0 Environment
      tags: {}
