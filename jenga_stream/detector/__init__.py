"""Stage 1: a CenterNet-style brick detector in plain PyTorch, sized for 2 CPU cores.

config.py (hyper-parameters), model.py (the nn.Module), postprocess.py (numpy decoding
and NMS), targets.py (training targets), data.py (samples and augmentation),
train.py (the training loop), infer.py (shipped weights -> Detections),
evaluate.py (COCO AP with pycocotools).
"""
