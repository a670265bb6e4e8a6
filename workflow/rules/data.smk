# Demonstrations -> split manifest (SHA-256) -> verification -> per-frame cache -> vision features.


rule demos:
    output:
        f"{RESULTS}/data/demos/task{{task}}.hdf5",
    log:
        f"{RESULTS}/logs/data/demos_task{{task}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/data/demos_task{{task}}.tsv"
    threads: 1
    params:
        n=config["data"]["demos_per_task"],
        camera_size=config["sim"]["camera_size"],
    shell:
        "geocond demos --task {wildcards.task} --n {params.n} --camera-size {params.camera_size} "
        "--out {output:q} > {log:q} 2>&1"


rule manifest:
    input:
        demo_files(),
    output:
        MANIFEST,
    log:
        f"{RESULTS}/logs/data/manifest.log",
    params:
        n_train=config["data"]["n_train"],
        n_heldout=config["data"]["n_heldout"],
        seed=config["data"]["split_seed"],
        lock=official_lock_args(),
    shell:
        "geocond manifest make --demos {input:q} --n-train {params.n_train} --n-heldout {params.n_heldout} "
        "--seed {params.seed} {params.lock} --out {output:q} > {log:q} 2>&1"


# Runs before anything is trained: a changed, missing or extra demo file stops the workflow here.
rule verify_manifest:
    input:
        manifest=MANIFEST,
        demos=demo_files(),
    output:
        touch(VERIFIED),
    log:
        f"{RESULTS}/logs/data/verify_manifest.log",
    shell:
        "geocond manifest verify {input.manifest:q} > {log:q} 2>&1"


rule cache:
    input:
        demos=demo_files(),
        manifest=MANIFEST,
        verified=VERIFIED,
    output:
        cache_file("{task}"),
    log:
        f"{RESULTS}/logs/data/cache_task{{task}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/data/cache_task{{task}}.tsv"
    threads: 1
    params:
        settings=shell_json({"sim": config["sim"]}),
    shell:
        "geocond cache --manifest {input.manifest:q} --task {wildcards.task} "
        "--settings {params.settings} --out {output:q} > {log:q} 2>&1"


# Frozen vision-tower features, once per cached frame, shared by every condition and seed.
rule vision_features:
    input:
        cache_file("{task}"),
    output:
        vision_file("{task}"),
    log:
        f"{RESULTS}/logs/data/vision_task{{task}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/data/vision_task{{task}}.tsv"
    threads: 1
    resources:
        gpu=config["resources"]["gpu"],
    params:
        settings=shell_json({"backbone": config["backbone"]}),
        device=config["device"],
    shell:
        "geocond vision-features --cache {input:q} --settings {params.settings} "
        "--device {params.device:q} --threads {threads} --out {output:q} > {log:q} 2>&1"
