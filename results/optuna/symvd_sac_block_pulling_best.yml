# Best of study 'symvd_sac_block_pulling': trial 3, value 0.1, trials: 5 complete, 0 pruned, 0 failed, 1 running.
# Paste this entry into zoo_configs/<algo>.yml (it replaces the entry of the same env id).
symvd/BlockPulling-v0:
  ema_factor: 0.17189390169240326
  kd: 3.1511983748567824
  kp: 0.3918440564940646
  lambda_max: 1.0002287496346898
