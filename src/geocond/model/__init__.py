"""Models: the policy interface (``interface``), the frozen Qwen3.5 host (``backbone``) with LoRA,
token adapters and the action head (``policy``), the Eq. 1 decay-gate adapter (``gate``), the
frame diagnostic's MLP (``state_mlp``), frozen vision features (``vision``), the tokenizer and the
parameter counts.

Heavy imports (torch, transformers, peft) happen when a submodule is imported, not here.
"""
