# Reference fixture for nrdf-manifolds: the official NRDF architecture (hynann/NRDF at commit
# e7dadbc, configs/train.yaml) with smaller distance-network widths, and seeded random weights.
data:
  data_dir: none
  amass_dir: none
  sample_pt: 100000
  num_pts: 10000
experiment:
  bodymodel: smpl
  root_dir: none
  type: BaseTrainer
  exp_name: fixture
  num_part: 21
  val: False
  test: False
model:
  DFNet:
    name: 'DFNet'
    total_dim: 960
    in_dim: 126
    num_parts: 21
    output_size: 1
    num_layers: 5
    ff_enc: False
    dims: 32, 64, 128, 64, 32, 16
    act: softplus
    beta: 100
  StrEnc:
    use: True
    name: 'StructureEncoder'
    out_dim: 6
    in_dim: 84
    num_part: 21
    pose_enc: False
    num_layers: 2
    ff_enc: False
    act: softplus
    beta: 100
    smpl_mapping: -1,-1,-1,0,1,2,3,4,5,6,7,8,8,8,11,12,13,15,16,17,18
train:
  device: cpu
  batch_size: 4
  continue_train: true
  optimizer: Adam
  optimizer_param: 0.0001
  eval: False
  num_worker: 1
  max_epoch: 1
  loss_type: l1
  man_loss: 0.1
  dist: 0.5
  eikonal: 0.0
  body_enc: true
  train_stage_1: 100000
  train_stage_2: 100000
  square: False
  abs: True
