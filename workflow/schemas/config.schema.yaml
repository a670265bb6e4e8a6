$schema: "https://json-schema.org/draft/2020-12/schema"
description: geocond workflow configuration (validated when the workflow starts)
type: object
additionalProperties: false

definitions:
  condition:
    description: a condition of geocond.conditions.CONDITIONS (checked against the registry when the workflow starts)
    type: string
  train:
    description: geocond.train.configuration.TrainConfig fields (threads aside)
    type: object
    additionalProperties: false
    properties:
      steps: {type: integer, minimum: 1, maximum: 10000000, description: "optimizer steps: at most 10**7, over 3,000x the paper's 3,000 (geocond.train.configuration.TrainConfig.bounds)"}
      batch_size: {type: integer, minimum: 1, maximum: 1024, description: "demonstrations per batch, each a whole episode through the host: at most 1024, 32x the paper's 32 and twice LIBERO-Spatial's 500 demonstrations"}
      lr: {type: number, exclusiveMinimum: 0}
      weight_decay: {type: number, minimum: 0}
      warmup_steps: {type: integer, minimum: 0, maximum: 10000000, description: "steps of learning-rate warm-up: at most the bound on steps"}
      grad_clip: {type: number, minimum: 0}
      prev_action_noise_std: {type: number, minimum: 0, description: Gaussian noise on the previous-action input}
      event_weight: {type: number, minimum: 0, description: gripper-event proximity weight (geocond.train.batching.event_weights)}
      event_tau: {type: number, exclusiveMinimum: 0, description: its decay in steps}
      log_every: {type: integer, minimum: 1, maximum: 10000000, description: "steps between loss-curve points: at most the bound on steps"}
      checkpoint_every: {type: integer, minimum: 1, maximum: 10000000, description: "a multiple of log_every, at most the bound on steps"}
      converged_max_l1: {type: number, description: final L1 at or below which a run counts as converged}
      shuffle_seed: {type: integer, minimum: 0, description: "seed of f0-shuffled's training-time permutation (numpy's default_rng takes no negative seed)"}
      compile: {type: boolean, description: "torch.compile the policy's forward (inductor, every batch padded to the longest sequence); compiled kernels round differently from eager ones"}
      threads: {type: integer, minimum: 1, description: torch threads per training job (the job's threads, not a result setting)}
  policy:
    description: geocond.model.configuration_geocond.GeocondConfig fields shared by every condition
    type: object
    additionalProperties: false
    properties:
      chunk: {type: integer, minimum: 1, description: actions predicted per step (K)}
      open_loop_steps: {type: integer, minimum: 1, description: "actions of each chunk executed before the next query (1: receding horizon; at most chunk)"}
      action_dim: {type: integer, minimum: 1}
      prev_action_steps: {type: integer, minimum: 0}
      num_cameras: {type: integer, minimum: 0}
      vision_scale: {type: number}
      lora_rank: {type: integer, minimum: 1}
      lora_alpha: {type: number}
      lora_dropout: {type: number, minimum: 0, maximum: 1}
      lora_targets: {type: array, items: {type: string}}
      head_hidden: {type: integer, minimum: 1}
      input_proj_bias: {type: boolean}
      gate_init_std: {type: number, minimum: 0}

properties:
  study:
    type: object
    additionalProperties: false
    properties:
      conditions: {type: array, items: {$ref: "#/definitions/condition"}, minItems: 1, uniqueItems: true}
      seeds: {type: array, items: {type: integer, minimum: 0}, minItems: 1, uniqueItems: true}
      tasks: {type: array, items: {type: integer, minimum: 0, maximum: 9}, minItems: 1, uniqueItems: true}
    required: [conditions, seeds, tasks]
  data:
    type: object
    additionalProperties: false
    properties:
      source: {type: string, enum: [scripted, official], description: scripted expert demos or the official LIBERO-Spatial HDF5 files}
      official_dir: {type: ["string", "null"], description: folder of the official libero_spatial *_demo.hdf5 files (source official)}
      official_lock: {type: string, description: "lock file pinning the official files' SHA-256 (written at their first verification; commit it)"}
      demos_per_task: {type: integer, minimum: 1, description: scripted demonstrations per task}
      n_train: {type: integer, minimum: 1, maximum: 50, description: "training demonstrations per task (scripted at most demos_per_task): at most 50, a LIBERO-Spatial task's initial states and official demonstrations"}
      n_heldout: {type: integer, minimum: 1, maximum: 50, description: "held-out initial states per task (scripted n_train + n_heldout <= 50): at most 50, a LIBERO-Spatial task's initial states"}
      split_seed: {type: integer, minimum: 0, description: "seed of the manifest's split (numpy's default_rng takes no negative seed)"}
    required: [source, official_dir, official_lock, demos_per_task, n_train, n_heldout, split_seed]
  sim:
    description: geocond.sim.env.SimConfig fields
    type: object
    additionalProperties: false
    properties:
      camera_size: {type: integer, minimum: 8, maximum: 1024, description: "square render size of both cameras: at most 1024, 8x the paper's 128; demos store every frame (3 MB each at 1024), and MuJoCo's offscreen buffer fails beyond the GL's renderbuffer limit"}
      multisample: {type: boolean, description: MSAA (costly on CPU)}
      reflections: {type: boolean, description: floor reflections (costly on CPU)}
      shadows: {type: boolean}
      render_max_faces: {type: ["integer", "null"], minimum: 100, description: "visual meshes are drawn with at most this many faces (decimated, rendering only); null draws the full meshes"}
      view_cull: {type: boolean, description: "leave out, per camera, the geoms wholly outside its view (identical images, less work)"}
      settle_steps: {type: integer, minimum: 0, maximum: 10000, description: "no-op steps after reset: at most the bound on max_steps"}
      max_steps: {type: integer, minimum: 1, maximum: 10000, description: "step limit of a rollout at 20 Hz: at most 10,000 (500 s), 45x LIBERO-Spatial's 220, each step stored in the cell's trajectory"}
      hard_reset: {type: boolean}
    required: [camera_size, max_steps]
  backbone:
    description: geocond.model.backbone.BackboneConfig fields
    type: object
    additionalProperties: false
    properties:
      source: {type: string, description: "'tiny', 'qwen3.5-0.8b' (random init), a checkpoint folder, or a cached HF repo id"}
      seed: {type: integer, minimum: 0, description: random-init seed of a shipped architecture}
      dtype: {type: string, enum: [float32, bfloat16, float16]}
      attn_implementation: {type: string, enum: [sdpa, eager]}
    required: [source]
  policy: {$ref: "#/definitions/policy"}
  train:
    description: the train section every condition shares (condition_overrides may change it per condition)
    allOf: [{$ref: "#/definitions/train"}, {required: [log_every, checkpoint_every]}]
  condition_overrides:
    description: per-condition overrides of the policy and train sections
    type: object
    propertyNames: {$ref: "#/definitions/condition"}
    additionalProperties:
      type: object
      additionalProperties: false
      properties:
        policy: {$ref: "#/definitions/policy"}
        train: {$ref: "#/definitions/train"}
  evaluate:
    type: object
    additionalProperties: false
    properties:
      threads: {type: integer, minimum: 1}
    required: [threads]
  fit:
    description: closed-loop fit check (beyond the paper), every study policy on a few of its own training initial states
    type: object
    additionalProperties: false
    properties:
      n_states: {type: integer, minimum: 1, maximum: 50, description: "training initial states evaluated per (condition, seed, task) (at most data.n_train, so at most 50)"}
    required: [n_states]
  frame:
    description: frame-relabeling diagnostic (Sec. 3.3), state-only policies
    type: object
    additionalProperties: false
    properties:
      task: {type: integer, minimum: 0, description: a task of study.tasks}
      policies: {type: array, items: {type: string}, uniqueItems: true, description: state policies of geocond.policies.STATE_POLICIES}
      angles: {type: array, items: {type: number}, minItems: 1}
      n_states: {type: integer, minimum: 1, maximum: 50, description: "training initial states evaluated per angle (at most data.n_train, so at most 50)"}
      seed: {type: integer, minimum: 0}
      train: {allOf: [{$ref: "#/definitions/train"}, {required: [log_every, checkpoint_every]}]}
      policy: {$ref: "#/definitions/policy"}
    required: [task, policies, angles, n_states, seed, train]
  layout:
    description: layout-shift diagnostic (Sec. 3.4)
    type: object
    additionalProperties: false
    properties:
      conditions: {type: array, items: {$ref: "#/definitions/condition"}, uniqueItems: true}
      seed: {type: integer, minimum: 0}
      tasks: {type: array, items: {type: integer, minimum: 0}, description: tasks of study.tasks}
      shifts_cm: {type: array, items: {type: number, minimum: 0}, minItems: 1}
    required: [conditions, seed, tasks, shifts_cm]
  knockout:
    description: test-time gate knockout (beyond the paper)
    type: object
    additionalProperties: false
    properties:
      conditions: {type: array, items: {$ref: "#/definitions/condition"}, uniqueItems: true}
      seeds: {type: array, items: {type: integer, minimum: 0}}
      modes: {type: array, items: {type: string}, uniqueItems: true, description: geocond.experiments.KNOCKOUT_MODES}
    required: [conditions, seeds, modes]
  videos:
    description: rollout videos in the report (geocond.evaluate.videos)
    type: object
    additionalProperties: false
    properties:
      experiments: {type: array, items: {type: string}, uniqueItems: true, description: selections of geocond.workflow_config.VIDEO_SELECTIONS}
      size: {type: integer, minimum: 32, maximum: 1024, multipleOf: 2, description: "pixels per camera (even, for H.264): at most 1024, as sim.camera_size"}
      frame_every: {type: integer, minimum: 1, description: one frame per N control steps}
    required: [experiments, size, frame_every]
  device:
    description: "torch device for training, vision features and rollouts: auto (CUDA when available, else CPU), cpu, cuda, cuda:N"
    type: string
    pattern: "^(auto|cpu|cuda(:[0-9]+)?)$"
  resources:
    type: object
    additionalProperties: false
    properties:
      gpu: {type: integer, minimum: 0, description: GPUs per training/evaluation job}
      train_mem_mb: {type: integer, minimum: 1}
      evaluate_mem_mb: {type: integer, minimum: 1}
    required: [gpu, train_mem_mb, evaluate_mem_mb]
  analysis:
    type: object
    additionalProperties: false
    properties:
      records_dir:
        description: folder of supplied .jsonl episode records to analyse instead of the workflow's own; null uses the workflow's
        type: ["string", "null"]
      baseline:
        description: condition every other condition is compared with (one of study.conditions)
        type: string
      contrasts:
        description: extra paired contrasts [a, b] of study.conditions; "wins" are keys where a succeeded and b failed
        type: array
        items:
          type: array
          items: {type: string}
          minItems: 2
          maxItems: 2
      failed_runs:
        description: runs that failed to converge, CONDITION:SEED (b1:0), declared for supplied records without training summaries; every contrast with the condition is also reported with the seed excluded from both conditions
        type: array
        default: []
        items: {type: string, pattern: "^[^:]+:[0-9]+$"}
        uniqueItems: true
    required: [records_dir, baseline, contrasts]
required: [study, data, sim, backbone, policy, train, condition_overrides, evaluate, fit, frame, layout, knockout, videos, device, resources, analysis]
