$schema: "https://json-schema.org/draft/2020-12/schema"
description: geocond workflow configuration
type: object
additionalProperties: false
properties:
  analysis:
    type: object
    additionalProperties: false
    properties:
      records_dir:
        description: folder of supplied .jsonl episode records to analyse instead of the workflow's own; null uses the workflow's
        type: ["string", "null"]
      baseline:
        description: condition every other condition is compared with
        type: string
      contrasts:
        description: extra paired contrasts [a, b]; "wins" are keys where a succeeded and b failed
        type: array
        items:
          type: array
          items: {type: string}
          minItems: 2
          maxItems: 2
    required: [records_dir, baseline, contrasts]
required: [analysis]
