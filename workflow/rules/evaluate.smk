# Closed-loop rollouts, one job per (experiment, policy, seed, task) cell: the main matrix, the
# closed-loop fit check, the frame relabeling (Sec. 3.3), the layout shift (Sec. 3.4) and the gate
# knockout. Which cells, variants and initial states each experiment has: the config keys of its
# geocond.experiments.EXPERIMENTS entry, read by geocond.workflow_config. A job starts the host
# and its task's simulator for its one cell, so a one-cell target reruns that cell alone; each cell
# also stores every episode's actions and poses (.traj.npz), from which `videos` replays a
# selection. The rules differ only in the config key of their experiments' tasks (the entries'
# tasks_key), and the main matrix's job also rolls out its task's fit cell, on the same simulator
# (its entry's rolls_out_with). On a cluster, `group:` names each (experiment, policy, seed), whose
# cells --group-components can submit together (profiles/slurm/config.yaml).


rule evaluate:
    input:
        policy=f"{train_dir('{policy}', '{seed}')}/policy",
        manifest=MANIFEST,
    output:
        records=cell_records(["{experiment}"]),
        trajectories=trajectory_files(cell_records(["{experiment}"])),
    log:
        f"{RESULTS}/logs/eval/{{experiment}}/{{policy}}_seed{{seed}}_task{{task}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/eval/{{experiment}}/{{policy}}_seed{{seed}}_task{{task}}.tsv"
    wildcard_constraints:
        experiment=_alternatives(experiments_on_tasks("study.tasks")),
        task=tasks_at("study.tasks"),
    priority: filmed_cells_first
    group:
        EVAL_GROUP
    threads: config["evaluate"]["threads"]
    resources:
        mem_mb=config["resources"]["evaluate_mem_mb"],
        gpu=config["resources"]["gpu"],
    params:
        experiments=job_experiment_names,
        settings=shell_json(eval_settings()),
        experiment=experiment_args,
        device=config["device"],
    shell:
        "geocond evaluate --experiment {params.experiments} --policy {input.policy:q} --manifest {input.manifest:q} "
        "--task {wildcards.task} --seed {wildcards.seed} {params.experiment} --settings {params.settings} "
        "--device {params.device:q} --threads {threads} --out {output.records:q} > {log:q} 2>&1"


# The main matrix and the fit check, one job per (condition, seed, task): the host and the task's
# simulator start once for both cells (~15 s a job on a CPU). The cells are files of their own, but
# a change of fit.n_states reruns the job, the main cell too (the same records).
use rule evaluate as evaluate_main with:
    output:
        records=cell_records(SHARED_JOB_EXPERIMENTS),
        trajectories=trajectory_files(cell_records(SHARED_JOB_EXPERIMENTS)),
    log:
        f"{RESULTS}/logs/eval/{'+'.join(SHARED_JOB_EXPERIMENTS)}/{{policy}}_seed{{seed}}_task{{task}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/eval/{'+'.join(SHARED_JOB_EXPERIMENTS)}/{{policy}}_seed{{seed}}_task{{task}}.tsv"
    wildcard_constraints:
        policy=_alternatives(CONDITIONS),
        task=tasks_at("study.tasks"),
    group:
        SHARED_EVAL_GROUP


use rule evaluate as evaluate_layout with:
    wildcard_constraints:
        experiment=_alternatives(experiments_on_tasks("layout.tasks")),
        task=tasks_at("layout.tasks"),


use rule evaluate as evaluate_frame with:
    wildcard_constraints:
        experiment=_alternatives(experiments_on_tasks("frame.task")),
        task=tasks_at("frame.task"),


# Replays of a fixed selection of recorded episodes (geocond.workflow_config.VIDEO_SELECTIONS), both
# cameras side by side, one job per experiment (one simulator per task); each video also gets an
# HTML page that embeds it, which the report shows.
rule videos:
    input:
        records=lambda wildcards: video_records(wildcards.experiment),
        trajectories=lambda wildcards: trajectory_files(video_records(wildcards.experiment)),
    output:
        report(
            directory(f"{RESULTS}/videos/{{experiment}}"),
            patterns=["{policy}/seed{seed}/task{task}/{variant}/episode{episode}-{outcome}.html"],
            caption="../report/videos.rst",
            category="Videos",
            subcategory="{experiment}",
            labels={
                "policy": "{policy}",
                "seed": "{seed}",
                "task": "{task}",
                "variant": "{variant}",
                "episode": "{episode}",
                "outcome": "{outcome}",
            },
        ),
    log:
        f"{RESULTS}/logs/videos/{{experiment}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/videos/{{experiment}}.tsv"
    wildcard_constraints:
        experiment=_alternatives(VIDEO_SELECTIONS),
    priority: 2
    resources:
        mem_mb=config["resources"]["evaluate_mem_mb"],
    params:
        size=config["videos"]["size"],
        frame_every=config["videos"]["frame_every"],
    shell:
        "geocond videos {input.records:q} --size {params.size} --frame-every {params.frame_every} "
        "--out {output:q} > {log:q} 2>&1"
