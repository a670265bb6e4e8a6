# geocond: "Geometry Conditioning in an Embodied SLM", end to end.
# config -> rules (workflow/rules/*.smk) -> one geocond command each -> library (src/geocond).
from snakemake.utils import min_version, update_config, validate

min_version("9.0")


configfile: "config/config.yaml"


report: "workflow/report/workflow.rst"


include: "workflow/rules/common.smk"


# Snakemake hands nested --config values over as strings ("5", "null"): read them as YAML, as a
# config file is read, so `--config train='{steps: 5}'` sets an integer.
update_config(config, command_line_config(workflow_internal("config_settings.config_args") or []))
validate(config, "workflow/schemas/config.schema.yaml")
# What the schema cannot say (geocond.workflow_config): stops here, before any job is planned.
stop_on_config_problems()


include: "workflow/rules/data.smk"
include: "workflow/rules/train.smk"
include: "workflow/rules/evaluate.smk"
include: "workflow/rules/analysis.smk"


rule all:
    default_target: True
    input:
        all_targets(),


# Before the first job of a real run (not a dry-run): a CUDA device must exist where jobs run here,
# and the demonstrations must be those the manifest (and, for official data, the lock) pinned.
onstart:
    stop_on_missing_device()
    check_demos_at_start()


# After a successful run: the policies that failed their own training states (the fit check).
onsuccess:
    report_policies_that_did_not_fit()
