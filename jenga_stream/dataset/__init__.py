"""The benchmark dataset: ground truth per image, BOP and COCO writers, generation, preview."""
