$schema: "https://json-schema.org/draft/2020-12/schema"
description: headfit workflow configuration (config/config.yaml)
type: object
properties:
  samples:
    type: string
    description: the sample sheet (TSV), relative to the project root
    default: config/samples.tsv
  results:
    type: string
    description: output folder
    default: results
  frames:
    type: object
    default: {}
    additionalProperties: false
    properties:
      n_frames:
        type: integer
        minimum: 1
        maximum: 100000
        default: 250
        description: frames sampled uniformly over each video
      min_frames:
        type: integer
        minimum: 1
        default: 30
        description: fewer decodable frames than this fails the video
      max_side:
        type: integer
        minimum: 0
        default: 0
        description: resize frames so the longest side is at most this (0 keeps the size)
      jpeg_quality:
        type: integer
        minimum: 1
        maximum: 100
        default: 95
      allow_truncated:
        type: boolean
        default: false
        description: use the decodable part of a truncated video instead of failing
  landmarks:
    type: object
    default: {}
    additionalProperties: false
    properties:
      detector:
        type: string
        enum: [hog, cnn]
        default: hog
      detect_max_side:
        type: integer
        minimum: 64
        default: 960
        description: faces are detected on frames shrunk to this longest side
      upsample:
        type: integer
        minimum: 0
        maximum: 2
        default: 0
      min_frontal:
        type: integer
        minimum: 1
        default: 6
        description: fewer frontal frames than this fails the video
      backend:
        type: string
        enum: [dlib, onnx]
        default: dlib
        description: 68-point landmarks from dlib, or from a FAN-style ONNX heatmap model
      onnx_model:
        type: string
        default: ""
      onnx_input_size:
        type: integer
        minimum: 16
        default: 256
      onnx_mean:
        type: array
        items: {type: number}
        minItems: 3
        maxItems: 3
        default: [0.0, 0.0, 0.0]
      onnx_std:
        type: array
        items: {type: number, exclusiveMinimum: 0}
        minItems: 3
        maxItems: 3
        default: [1.0, 1.0, 1.0]
      onnx_crop_scale:
        type: number
        exclusiveMinimum: 0
        default: 1.25
  synth:
    type: object
    default: {}
    additionalProperties: false
    description: how `synth` rows of the sample sheet are rendered (headfit synth)
    properties:
      n_frames:
        type: integer
        minimum: 2
        default: 80
      width:
        type: integer
        minimum: 64
        default: 960
      height:
        type: integer
        minimum: 64
        default: 540
      fps:
        type: number
        exclusiveMinimum: 0
        default: 30
      azimuth_span:
        type: number
        exclusiveMinimum: 0
        maximum: 360
        default: 360
      out_of_span_mm:
        type: number
        minimum: 0
        default: 3.0
      hair:
        type: string
        enum: [bald, short]
        default: bald
required:
  - samples
additionalProperties: true
