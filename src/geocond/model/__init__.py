"""Model: frozen Qwen3.5 host, LoRA, token adapters, decay-gate adapter, action head, vision features.

Heavy imports (torch, transformers, peft) happen when a submodule is imported, not here.
"""
