"""The starnav trainer: learn the probe pose (x, z, yaw) from the two camera images of a starnav dataset.

Modules, one job each: cli (Click commands, one-line errors),
images (decode, point-source-keeping pooling, stacking), data (torch Dataset), targets (pose <-> network outputs), model (torchvision
adaptation), timeinput (--time-input: the epoch as features beside the image's), distributed (torchrun/DDP), checkpoint (atomic save/load),
train (the run), infer (running a checkpoint), metrics (physical errors), evaluate, predict, plots.
The dataset checks and the hash split are the core's (:mod:`starnav.data.check`,
:mod:`starnav.data.split`).  Importing this package
or trainer.cli does not import torch.
"""
