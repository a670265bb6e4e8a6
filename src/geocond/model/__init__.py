"""Models: the policy types (``policy_types``), the policy interface every policy implements
(``pretrained``), the policies (``modeling_geocond``: the frozen Qwen3.5 host with LoRA, token
adapters and the action head; ``modeling_state_mlp``: the frame diagnostic's MLP) with their
configurations (``configuration_base``, ``configuration_geocond``, ``configuration_state_mlp``),
building, saving and loading them (``factory``, ``saved_policy``), the host (``backbone``, its
configuration ``configuration_backbone``, its CPU kernels ``delta_rule``, random-weight checkpoint
folders ``random_checkpoint``), the Eq. 1 decay-gate adapter (``gate``), frozen vision features
(``vision``), the tokenizers (``tokenizer``) and the trainable-parameter counts (``params``).

Heavy imports (torch, transformers, peft) happen when a submodule is imported, not here.
"""
