# Best of study 'symvd_sac_block_reaching': trial 0, value 1, trials: 12 complete, 0 pruned, 0 failed.
# Paste this entry into zoo_configs/<algo>.yml (it replaces the entry of the same env id).
symvd/BlockReaching-v0:
  ema_factor: 0.26546149150390186
  kd: 3.114157810617098
  kp: 0.5307680386359827
  lambda_max: 2.205526752143288
