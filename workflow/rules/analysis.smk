# Every record and training summary -> summary.json, LaTeX tables and figures (Sec. 2 "Protocol",
# Sec. 3, App. B, App. C).


rule analyze:
    input:
        records=analysis_record_files(),
        training=training_summaries(),
    output:
        summary=report(
            f"{RESULTS}/analysis/summary.json",
            caption="../report/summary.rst",
            category="Analysis",
        ),
        tables=report(
            directory(f"{RESULTS}/analysis/tables"),
            patterns=["{table}.html"],
            caption="../report/tables.rst",
            category="Tables",
        ),
        figures=report(
            directory(f"{RESULTS}/analysis/figures"),
            patterns=["{figure}.png"],
            caption="../report/figures.rst",
            category="Figures",
        ),
    log:
        f"{RESULTS}/logs/analysis/analyze.log",
    benchmark:
        f"{RESULTS}/benchmarks/analysis/analyze.tsv"
    params:
        baseline=config["analysis"]["baseline"],
        contrasts=contrast_args(),
        failed_runs=failed_run_args(),
        training=lambda wildcards, input: shell_words("--training", *input.training) if input.training else "",
        out=lambda wildcards, output: Path(output.summary).parent,
    shell:
        "geocond analyze {input.records:q} --out {params.out:q} --baseline {params.baseline:q} "
        "{params.contrasts} {params.failed_runs} {params.training} > {log:q} 2>&1"


# The end effector's paths seen from above, from the trajectories stored beside the records
# (geocond.analysis.trajectory_figures.TRAJECTORY_FIGURES): per (condition, task) of the main matrix, and
# the frame diagnostic's policy x angle grid.
rule trajectory_figures:
    input:
        records=lambda wildcards: eval_records(wildcards.experiment),
        trajectories=lambda wildcards: trajectory_files(eval_records(wildcards.experiment)),
    output:
        report(
            directory(f"{RESULTS}/trajectories/{{experiment}}"),
            patterns=["{figure}.png"],
            caption="../report/trajectories.rst",
            category="Trajectories",
            subcategory="{experiment}",
        ),
    log:
        f"{RESULTS}/logs/trajectories/{{experiment}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/trajectories/{{experiment}}.tsv"
    wildcard_constraints:
        experiment=_alternatives(TRAJECTORY_FIGURES),
    shell:
        "geocond trajectories {input.records:q} --out {output:q} > {log:q} 2>&1"


# Snakemake deletes a job's outputs before it runs, so a rejected analysis would leave no summary.
# After every accepted one, `all` copies it to last_good_analysis(), outside any rule's outputs until
# that copy runs: results/analysis-last-good for the workflow's records, a folder per supplied
# records folder otherwise (with records_dir set, no rule writes results/analysis-last-good).
rule keep_last_good_analysis:
    input:
        summary=rules.analyze.output.summary,
        tables=rules.analyze.output.tables,
        figures=rules.analyze.output.figures,
    output:
        directory(last_good_analysis()),
    log:
        f"{RESULTS}/logs/analysis/keep_last_good.log",
    localrule: True
    shell:
        "(mkdir -p {output:q} && cp -R {input.summary:q} {input.tables:q} {input.figures:q} {output:q}/) > {log:q} 2>&1"
