# geocond: "Geometry Conditioning in an Embodied SLM", end to end.
# config -> rules (workflow/rules/*.smk) -> one geocond command each -> library (src/geocond).
from snakemake.utils import min_version, validate

min_version("9.0")


configfile: "config/config.yaml"


validate(config, "workflow/schemas/config.schema.yaml")


include: "workflow/rules/common.smk"


check_vocabulary()


include: "workflow/rules/data.smk"
include: "workflow/rules/train.smk"
include: "workflow/rules/evaluate.smk"
include: "workflow/rules/analysis.smk"


onstart:
    check_demos_at_start()


rule all:
    input:
        all_targets(),
    default_target: True
