"""Learned priors, trained here: `priorzoo distill {data,idm,policy,success,vip,progress,report}`.

The paper's recipe (sections 4.3, 5.1, appendix A.1 and A.3), on CPU-sized data:

    data     rendered rollouts of the 8 tasks: the scripted expert with action noise (the
             stand-in for Seer's generated videos) and random actions      (data.py)
    idm      inverse dynamics model rho(o_t, o_{t+1}) -> a_t, or a wider window (idm.py)
    policy   videos -> IDM pseudo-actions -> multi-task M_pi(o | T)        (policy.py)
    success  frames + ground-truth success -> M_R(o | T), threshold chosen on held-out data
    vip      the VIP objective on the task videos -> phi for -||phi(o) - phi(g)||  (indomain_vip.py)
    progress the same phi and value, trained to regress the fraction of a video left (progress.py)
    report   reports/learned_priors/quality.md from the shipped checkpoints

Networks (nets.py) share the paper's downsample model; `paper` size is the appendix's 128
planes, `cpu` 32. Training (training.py) is one seeded, resumable AdamW + cosine loop. Each
pipeline writes a priorzoo.checkpoint folder (config.json, model.safetensors, README.md) whose
config records the exact command that re-creates it and its measured quality; the priors load
through the registry as `policy=distilled@PATH`, `success=classifier@PATH`,
`value=vip-indomain@PATH`, `value=progress@PATH` (priorzoo/priors/learned.py). Videos from another generator: see
videos.py for the folder layout.
"""
