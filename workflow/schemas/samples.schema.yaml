$schema: "https://json-schema.org/draft/2020-12/schema"
description: one row of the sample sheet (config/samples.tsv); headfit.samples checks paths and ids
type: object
properties:
  subject:
    type: string
    pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$"
  video:
    type: string
    pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$"
  path:
    type: string
    minLength: 1
    description: video file or folder of images
  annotations:
    type: string
  lidar:
    type: string
  ground_truth:
    type: string
  reference:
    type: string
  reconstruction:
    type: string
    pattern: "^$|^compute$|^(colmap|meshroom):.+"
  synth:
    type: string
  masks:
    type: string
    description: folder of reference head masks, one per photo (NAME_mask.png or NAME.png)
  masks_orientation:
    type: string
    enum: ["", "auto", "stored", "upright"]
    description: how the masks were drawn, on the photos as stored (the sensor's grid) or upright; auto (the default) tells it from each mask's size and refuses where the size cannot tell
required:
  - subject
  - video
  - path
additionalProperties: false
