"""Where and how the networks run: the CPU's capability (cpu.py), the one runtime choice
made at start-up for every command that runs a network (choice.py), and the network
engines behind it: torch eager / bf16 fast variants and ONNX Runtime (engines.py,
onnx_export.py)."""
