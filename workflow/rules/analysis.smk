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
            patterns=["{name}.html"],
            caption="../report/tables.rst",
            category="Tables",
        ),
        figures=report(
            directory(f"{RESULTS}/analysis/figures"),
            patterns=["{name}.png"],
            caption="../report/figures.rst",
            category="Figures",
        ),
    params:
        baseline=config["analysis"]["baseline"],
        contrasts=contrast_args(),
        failed_runs=failed_run_args(),
        training=lambda wildcards, input: f"--training {' '.join(input.training)}" if input.training else "",
        out=lambda wildcards, output: Path(output.summary).parent,
    log:
        f"{RESULTS}/logs/analysis/analyze.log",
    benchmark:
        f"{RESULTS}/benchmarks/analysis/analyze.tsv"
    conda:
        "../envs/geocond.yaml"
    shell:
        "geocond analyze {input.records} --out {params.out} --baseline {params.baseline} "
        "{params.contrasts} {params.failed_runs} {params.training} > {log} 2>&1"
