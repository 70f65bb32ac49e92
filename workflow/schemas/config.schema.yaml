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
      min_photos:
        type: integer
        minimum: 1
        default: 12
        description: fewer photos than this fails a folder of photos
      max_side:
        type: integer
        minimum: 0
        default: 0
        description: resize frames so the longest side is at most this (0 keeps the size)
      max_photo_side:
        type: integer
        minimum: 0
        default: 4096
        description: photos with a longer side are read reduced to it, whatever max_side says (0 keeps every size)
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
        enum: [auto, hog, cnn]
        default: auto
        description: "dlib's HOG or CNN (MMOD) face detector; auto: the CNN on photo sets (finds 2-3 times more of their faces), HOG on videos (the CNN takes 2.5 s a frame)"
      detect_max_side:
        type: integer
        minimum: 64
        default: 960
        description: HOG detects faces on frames shrunk to this longest side
      cnn_max_side:
        type: integer
        minimum: 64
        default: 480
        description: the CNN detects faces on frames shrunk to this longest side
      upsample:
        type: integer
        minimum: 0
        maximum: 2
        default: 0
      min_frontal:
        type: integer
        minimum: 1
        default: 6
        description: fewer frontal frames than this fails a video
      min_frontal_photos:
        type: integer
        minimum: 1
        default: 3
        description: fewer frontal photos than this fails a photo set (a few dozen shots all around a head hold few frontal ones)
      track_gap:
        type: integer
        minimum: 0
        maximum: 30
        default: 3
        description: frames the detector misses between two detections at most this far apart get the predictor on the interpolated box (0 off)
      scan_step:
        type: integer
        minimum: 1
        maximum: 30
        default: 4
        description: videos are detected on every scan_step-th frame first, then on every frame within scan_step of a face; frames between two scanned frames without a face are not read (1 every frame; photo sets are always read in full)
      weak_score:
        type: number
        default: 0.35
        description: a detection scored below this, of a face within refine_max_yaw of frontal, gets its box redrawn around its own points and the predictor again
      refine_max_yaw:
        type: number
        minimum: 0
        default: 25.0
        description: weak detections of faces turned further than this (degrees) keep their box
      backend:
        type: string
        enum: [dlib, onnx]
        default: dlib
        description: 68-point landmarks from dlib, or from a FAN-style ONNX heatmap model
      max_pnp_error:
        type: number
        exclusiveMinimum: 0
        default: 0.12
        description: a face whose 68 points fit the model's mean landmarks (PnP) worse than this share of its inter-ocular distance is not counted as frontal
      jump_weight:
        type: number
        minimum: 0
        default: 2.0
        description: in a video, the subject's face is tracked from frame to frame at this cost per face size of jump of its centre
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
        default: 250
      width:
        type: integer
        minimum: 64
        default: 1920
      height:
        type: integer
        minimum: 64
        default: 1080
      fps:
        type: number
        exclusiveMinimum: 0
        default: 30.0
      azimuth_span:
        type: number
        exclusiveMinimum: 0
        maximum: 360
        default: 360.0
      out_of_span_mm:
        type: number
        minimum: 0
        default: 3.0
      hair:
        type: string
        enum: [bald, crop, short, voluminous, bun, receding, thin_crown]
        default: bald
        description: the hair where a row's synth spec does not name one (hair=...); every style but bald has volume (docs/synthetic.md)
      hair_recede_mm:
        type: number
        minimum: 0
        maximum: 40
        default: 0.0
        description: the hairline receded by this many mm at the front and the temples where a row's synth spec does not say (hair_recede_mm=...)
      scalp:
        type: string
        enum: [textured, bald_skin]
        default: textured
        description: >-
          the scalp's texture where a row's synth spec does not name one (scalp=...):
          textured (the face's fine skin texture all over) or bald_skin (low contrast
          and a sheen above the ears, as real bald skin; docs/benchmarks.md)
      top_pass:
        type: number
        minimum: 0
        maximum: 0.5
        default: 0.0
        description: share of the frames spent on a pass over the top of the head after the eye-level orbit (0 films no crown from above; docs/capturing.md)
  sfm:
    type: object
    default: {}
    additionalProperties: false
    description: structure from motion (pycolmap); see headfit/sfm.py
    properties:
      max_image_size:
        type: integer
        default: 1024
        description: SIFT runs on frames shrunk to this longest side (px)
        minimum: 0
      max_num_features:
        type: integer
        default: 2048
        description: SIFT features per frame
        minimum: 0
      features:
        type: string
        enum: [auto, colmap, opencv]
        default: auto
        description: "SIFT implementation: auto is COLMAP's on CUDA, OpenCV's on a CPU (about 4x faster than COLMAP's CPU SIFT)"
      max_keyframes:
        type: integer
        default: 125
        description: "a longer video maps every k-th frame (k = ceil(frames / this)) and registers the others by tracking and PnP (0: map every frame)"
        minimum: 0
      first_octave:
        type: integer
        default: 0
        description: 'SIFT first octave (-1 doubles the image first: finer features, 4x slower)'
      focal_factor:
        type: number
        default: 0.8
        description: initial focal length / longest side, when the frames carry no EXIF focal
        minimum: 0
      matching:
        type: string
        enum: [auto, sequential, exhaustive]
        default: auto
        description: auto is exhaustive for photo folders of at most 200 images, else sequential plus loop closing
      overlap:
        type: integer
        default: 6
        description: 'sequential matching: each frame with the next N'
        minimum: 0
      loop_every:
        type: integer
        default: 10
        description: 'loop closing: exhaustive matching among every k-th frame (0: off)'
        minimum: 0
      mapper:
        type: string
        default: incremental
        description: incremental (default) or global (GLOMAP); the other is the fallback
        enum:
        - incremental
        - global
      ba_global_ratio:
        type: number
        default: 1.6
        description: 'incremental mapper: global bundle adjustment when the model grew by this factor'
        minimum: 0
      min_pose_inliers:
        type: integer
        default: 30
        minimum: 4
        description: a frame joins the model with at least this many PnP inliers (COLMAP's default)
      min_pose_inlier_ratio:
        type: number
        default: 0.25
        minimum: 0
        maximum: 1
        description: and at least this share of its 2D-3D matches
      photo_max_image_size:
        type: integer
        default: 1920
        minimum: 64
        description: max_image_size for photo sets (image folders), whose views are far apart
      photo_max_num_features:
        type: integer
        default: 8192
        minimum: 1
        description: max_num_features for photo sets
      photo_first_octave:
        type: integer
        default: -1
        description: first_octave for photo sets (-1 finds the finer features wide baselines need)
      photo_min_pose_inliers:
        type: integer
        default: 15
        minimum: 4
        description: min_pose_inliers for photo sets (a photo seen from few others has few inliers)
      photo_min_pose_inlier_ratio:
        type: number
        default: 0.1
        minimum: 0
        maximum: 1
        description: min_pose_inlier_ratio for photo sets
      stretch_exposure:
        type: boolean
        default: false
        description: >-
          OpenCV's SIFT sees each frame brightened so that its 99.5th percentile is
          white (its threshold is absolute, so a dark frame loses features)
      photo_stretch_exposure:
        type: boolean
        default: true
        description: stretch_exposure for photo sets, each photo metered on its own
      guided_matching:
        type: string
        enum: [never, always, missed]
        default: never
        description: >-
          match each pair again along the two-view geometry of its plain matches
          (more matches between views far apart, five times the matching time);
          missed does so only when the plain matches leave frames out of the model
      photo_guided_matching:
        type: string
        enum: [never, always, missed]
        default: missed
        description: guided_matching for photo sets, whose photos lie far apart
      min_registered_fraction:
        type: number
        default: 0.5
        description: fewer registered frames than this fraction fails the video
        minimum: 0
      head_frame:
        type: boolean
        default: true
        description: place the cameras relative to the head (a model of the head's own features after the room's), so a sitter who sways does not blur the head
      head_radius:
        type: number
        minimum: 0.05
        maximum: 1
        default: 0.3
        description: the head is what lies within this fraction of the median camera distance of the point the cameras look at
      head_contrast:
        type: number
        exclusiveMinimum: 0
        exclusiveMaximum: 0.1
        default: 0.005
        description: SIFT's contrast threshold for the head's features (skin is of low contrast)
      head_max_features:
        type: integer
        minimum: 100
        default: 4096
        description: at most this many head features a frame
      head_min_registered:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.9
        description: the head's model is used when it registers this share of the keyframes the room's did, else the room's cameras stay
      head_min_motion:
        type: number
        minimum: 0
        exclusiveMaximum: 0.1
        default: 0.0035
        description: the head's model is used when the head moved relative to the room by at least this share of the camera distance (95th percentile of its shift); a still sitter keeps the room's cameras
      photo_head_min_motion:
        type: number
        minimum: 0
        exclusiveMaximum: 0.1
        default: 0.02
        description: head_min_motion for photo sets, whose head model is placed less tightly (a still bust measured 1.1% and 0.45%)
      head_min_disc_px:
        type: integer
        minimum: 0
        default: 500
        description: the head's own model is made only where the disc the head's sphere projects to spans this many pixels of the frame (a 1080p orbit about 950, 540p 470)
      seed:
        type: integer
        default: 0
        description: random seed of RANSAC and the mappers
      deterministic:
        type: boolean
        default: true
        description: match and map on one thread, so reruns give the same model (COLMAP's CPU matcher on several threads now and then writes other matches for a few pairs; several mapping threads change the model at 1e-15, which later thresholds can amplify)
  dense:
    type: object
    default: {}
    additionalProperties: false
    description: depth maps and TSDF fusion; see headfit/dense.py
    properties:
      backend:
        type: string
        default: auto
        description: "auto: COLMAP's PatchMatch (cuda) when pycolmap has CUDA (pycolmap-cuda12), else the CPU plane sweep (cpu)"
        enum:
        - auto
        - cpu
        - cuda
      work_max_side:
        type: integer
        default: 640
        description: depth maps at this longest side (px)
        minimum: 0
      n_refs:
        type: integer
        default: 60
        description: reference frames that get a depth map
        minimum: 0
      n_src:
        type: integer
        default: 4
        description: neighbour frames per reference
        minimum: 0
      min_angle_deg:
        type: number
        default: 4.0
        description: smallest neighbour baseline angle seen from the head
        minimum: 0
      max_angle_deg:
        type: number
        default: 25.0
        description: largest neighbour baseline angle
        minimum: 0
      wide_max_angle_deg:
        type: number
        default: 40.0
        description: >-
          largest neighbour baseline angle for a frame with fewer than two
          neighbours within max_angle_deg (photos far apart)
        minimum: 0
      preferred_angle_deg:
        type: number
        default: 10.0
        description: neighbours nearest this angle first
        minimum: 0
      max_planes:
        type: integer
        default: 96
        description: most depth planes per sweep
        minimum: 0
      plane_step_px:
        type: number
        default: 1.0
        description: disparity step between planes for the widest neighbour (px)
        minimum: 0
      window:
        type: integer
        default: 7
        description: NCC window (odd, px)
        minimum: 0
      min_ncc:
        type: number
        default: 0.5
        description: drop depths with a lower NCC
        minimum: 0
      min_texture:
        type: number
        default: 1.5
        description: drop pixels whose window has a lower grey-level sd
        minimum: 0
      coarse_levels:
        type: integer
        minimum: 0
        maximum: 3
        default: 0
        description: "coarser sweeps (1/2, 1/4, ... of work_max_side, the same window) that fill the pixels the full-size sweep left without depth: smooth, low-texture skin"
      roi_radius:
        type: number
        default: 0.6
        description: region of interest radius / median camera distance to the head
        minimum: 0
      crop_margin:
        type: number
        default: 0.3
        description: "sweep only the box holding the middle 96% of the ROI's sparse points, grown by this fraction of its longer side (< 0: the whole frame)"
      consistency_rel:
        type: number
        default: 0.004
        description: depth agreement between maps (relative)
        minimum: 0
      min_consistent:
        type: integer
        default: 2
        description: other maps that must agree
        minimum: 0
      voxel_rel:
        type: number
        default: 0.0033333333333333335
        description: fusion voxel / median camera distance
        minimum: 0
      fusion:
        type: string
        enum: [poisson, tsdf]
        default: poisson
        description: "poisson: a watertight surface through the consistent samples, trimmed where none is near (closes the holes of smooth, weakly textured skin); tsdf: Open3D's TSDF (holes where fewer than min_weight maps agreed)"
      poisson_depth:
        type: integer
        minimum: 5
        maximum: 12
        default: 8
        description: octree depth of the Poisson surface over the samples' bounding box
      poisson_leaf_voxels:
        type: number
        minimum: 0
        default: 1.1
        description: "the Poisson octree's finest cell in fusion voxels, whatever the samples' extent (0: the bounding box over 2^poisson_depth, which a few stray samples set)"
      trim_voxels:
        type: number
        exclusiveMinimum: 0
        default: 4.0
        description: Poisson surface further than this many voxels from every sample is removed
      hull_fill:
        type: string
        enum: [image, none]
        default: image
        description: "image: fill the holes of the head's top (poisson only) from a visual hull of the head's outlines in the frames (G's mask refined by the image, as in silhouettes); none: the depth samples alone"
      hull_views:
        type: integer
        minimum: 4
        default: 24
        description: frames the visual hull is carved from, evenly spread over the registered ones
      hull_max_side:
        type: integer
        minimum: 64
        default: 640
        description: long side (px) of those frames
      hull_outliers:
        type: integer
        minimum: 0
        default: 1
        description: masks cut too small that the hull outvotes (it is the intersection of the outlines' cones); each one more costs accuracy
      hull_step_voxels:
        type: number
        exclusiveMinimum: 0
        default: 1.5
        description: the hull's grid step in fusion voxels
      hull_under_voxels:
        type: number
        minimum: 0
        default: 20.0
        description: a hull point with surface this many voxels beneath it bridges a concavity the depth maps saw, and is not added
      hull_min_points:
        type: integer
        minimum: 0
        default: 100
        description: fewer hull points than this are strays, not a hole, and nothing is filled
      trunc_voxels:
        type: number
        default: 4.0
        description: TSDF truncation in voxels
        minimum: 0
      min_weight:
        type: number
        default: 3.0
        description: TSDF weight a surface needs
        minimum: 0
  mesh:
    type: object
    default: {}
    additionalProperties: false
    description: filtering of mesh_raw into G (pymeshlab)
    properties:
      max_edge_factor:
        type: number
        default: 4.0
        description: remove faces with an edge longer than this times the median edge
        minimum: 0
      smooth_iterations:
        type: integer
        default: 5
        description: Laplacian smoothing steps
        minimum: 0
      max_hole_edges:
        type: integer
        default: 60
        description: 'close holes with at most this many edges (0: off)'
        minimum: 0
      patch_gap_edges:
        type: number
        default: 4.0
        description: "also keep components within this many median edges of the largest (0: the largest only, as in the paper)"
        minimum: 0
      min_patch_faces:
        type: integer
        default: 10
        description: smallest component kept near the largest one (faces)
        minimum: 1
      min_faces:
        type: integer
        default: 2000
        description: a G with fewer faces fails the video
        minimum: 0
  silhouettes:
    type: object
    default: {}
    additionalProperties: false
    description: the masks stage 2 takes its scalp features from (G's, or refined to the head's outline in each frame)
    properties:
      refine:
        type: string
        enum: [none, image]
        default: image
        description: "image: move G's mask to the head's outline in the frame (GrabCut, within `band`); none: G's mask (the paper)"
      band:
        type: number
        default: 0.2
        description: how far the outline may move from the rim of a hole in G, as a fraction of the square root of G's mask area
        exclusiveMinimum: 0
        maximum: 1
      tolerance:
        type: number
        default: 0.0
        description: "how far it may move from the rest of G's outline (same unit; 0: G's outline stays where G has no hole)"
        minimum: 0
        maximum: 1
      core:
        type: number
        default: 0.03
        description: G's mask shrunk by this fraction is the head for certain
        minimum: 0
      cut_size:
        type: integer
        default: 256
        description: the cut runs on the frame scaled so that the square root of G's mask area is this many px (never enlarged)
        minimum: 16
      iterations:
        type: integer
        default: 4
        description: GrabCut iterations
        minimum: 1
      max_change:
        type: number
        default: 0.25
        description: a cut changing more than this fraction of G's mask area is not trusted (the frame keeps G's mask)
        exclusiveMinimum: 0
      hull_surface:
        type: string
        enum: [rims, drop, keep]
        default: rims
        description: "G's surface that came from the dense stage's visual hull (dense/hull.ply): rims keeps it with the frame's cut deciding along it, drop casts G without it (its holes' rims cut from the frame as any), keep takes its outline (which errs outward)"
  fit:
    type: object
    default: {}
    additionalProperties: false
    description: the two-stage fit (paper section 3.3); stage 1, all-pose sampling, stage 2
    properties:
      model:
        type: string
        default: open
        description: '`open` (the shipped model) or a model NPZ'
      iterations:
        type: integer
        minimum: 1
        default: 9
        description: align-and-fit iterations of stage 1
      stage2_iterations:
        type: integer
        minimum: 1
        default: 60
        description: the most align-and-fit iterations of stage 2 (it stops earlier once converged)
      stage2_pose_iterations:
        type: integer
        minimum: 0
        default: 15
        description: stage 2 solves the head's scale in this many first iterations, then holds it (the rigid pose still follows) while the shape converges
      stage2_tol_mm:
        type: number
        minimum: 0
        default: 0.05
        description: stage 2 stops once a shape solve moves the head by less than this (RMS over the vertices, mm; 0 runs every iteration)
      stage2_face_weight:
        type: number
        minimum: 0
        default: 0.0
        description: "stage 2 holds S_front's face (model space) with this weight, counted in landmarks (0: only S_front's projected landmarks hold it)"
      stage2_surface_weight:
        type: number
        minimum: 0
        default: 3000.0
        description: "stage 2 pulls the model's cranium onto G's surface (two-sided nearest points) with this total weight, counted in landmarks (0: G's silhouettes only, the paper)"
      surface_max_dist:
        type: number
        exclusiveMinimum: 0
        default: 0.14
        description: pairs of the surface term further apart than this share of the head's width are left out
      surface_region:
        type: string
        enum: [cranium, head]
        default: cranium
        description: "the vertices the surface term moves (cranium: not the face, ears or neck; head: all but the neck)"
      surface_ear_margin_mm:
        type: number
        minimum: 0
        default: 15.0
        description: vertices this near an ear (mean shape, mm) are left out of the surface term
      hair_max_mm:
        type: number
        exclusiveMinimum: 0
        maximum: 300
        default: 120.0
        description: the hair layer S_outer reaches at most this far out of S_final along its normals (mm; docs/outputs.md)
      hair_min_mm:
        type: number
        minimum: 0
        maximum: 100
        default: 8.0
        description: stage 2 takes the scalp as covered by hair where G lies further than this outside stage 1's head, and only pulls the skin head in there (mm; 0 turns it off; docs/method.md)
      hair_colour_k:
        type: number
        minimum: 0
        default: 4.0
        description: stage 2 also takes the scalp as covered where its colour in the frames is hair's against the face's skin, by this many of the face's spreads (0 - by G's geometry alone)
      hair_spike:
        type: number
        minimum: 1
        default: 2.0
        description: a hair offset above this many times its ring's median (plus 2 mm) is cut back to it
      hair_smooth:
        type: integer
        minimum: 0
        maximum: 100
        default: 2
        description: rounds of smoothing of the hair layer's offsets over the mesh
      lam:
        type: number
        minimum: 0
        default: 100.0
        description: weight of the shape prior (lambda), residuals in model mm
      n_components:
        type: integer
        minimum: 0
        default: 0
        description: 'shape components fitted (0: all)'
      jawline:
        type: string
        enum: [none, frontal, contour]
        default: frontal
        description: 'detected jaw points 0-16: none, only near-frontal frames, or contour correspondences'
      jaw_max_yaw_deg:
        type: number
        minimum: 0
        default: 15.0
      allpose_sample:
        type: string
        enum: [auto, bins, all]
        default: auto
        description: >-
          the frames stage 2 fits. bins (the paper) is one frame per azimuth_step_deg
          within max_elevation_deg; all is every registered frame at any elevation, thinned
          to max_sampled_frames; auto is all for a photo set and bins for a video
      max_sampled_frames:
        type: integer
        minimum: 2
        default: 60
        description: the most frames allpose_sample all keeps, spread over the view directions
      azimuth_step_deg:
        type: number
        exclusiveMinimum: 0
        default: 15.0
        description: all-pose sampling step around the head (allpose_sample bins)
      max_elevation_deg:
        type: number
        minimum: 0
        default: 30.0
      scalp_points:
        type: integer
        minimum: 3
        default: 13
        description: 'scalp features per frame (odd; 3 = the paper: left, top, right)'
      scalp_weight:
        type: number
        minimum: 0
        default: 6.0
        description: weight of a scalp feature against a landmark
      scalp_match:
        type: string
        enum: [normal, extreme]
        default: normal
        description: "normal: where the model outline's normal through its extreme scalp point crosses G's silhouette; extreme: the silhouette's own furthest point per direction (the paper)"
      scalp_residual:
        type: string
        enum: [normal, point]
        default: point
        description: 'point: a feature constrains in 2D; normal: only across the contour'
      scalp_max_offset:
        type: number
        exclusiveMinimum: 0
        default: 0.15
        description: ignore a scalp feature further than this times the head width from the model
      scalp_min_coverage:
        type: number
        minimum: 0
        maximum: 1
        default: 0.6
        description: use a frame's scalp features only where G's silhouette (grown by 10% of the head width) holds this share of the projected upper head
      stage2_landmarks:
        type: string
        enum: [all, visible]
        default: all
        description: "S_front's projected landmarks in stage 2: in every sampled frame (the paper) or only where they face the camera"
      stage2_start:
        type: string
        enum: [front, mean]
        default: front
      scalp_rims:
        type: string
        enum: [skip, use]
        default: use
        description: "use: every silhouette extreme, as the paper; skip: no scalp feature where G's silhouette is the rim of a hole in G (measured worse on a bald-skin subject: 2.48 against 2.01 mm scalp error)"
      pose_scale:
        type: boolean
        default: true
        description: T_opt refines the scale as well (the paper's T_opt is rigid)
      min_fit_frames:
        type: integer
        minimum: 2
        default: 2
      outlier_factor:
        type: number
        exclusiveMinimum: 0
        default: 3.0
        description: drop landmarks whose error is above this times their median
      scalp_outlier_factor:
        type: number
        exclusiveMinimum: 0
        default: 10.0
        description: drop scalp features whose error is above this times their median
      subject_tau:
        type: number
        exclusiveMinimum: 0
        maximum: 2
        default: 0.15
        description: a face is the subject's when its landmarks lie within this (RMS / inter-ocular distance) of the frames' consensus on G (headfit/subject.py)
      subject_min_share:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.5
        description: the consensus must hold this share of the frames whose faces agree with it or with another face
      frame_rms_iod_steps:
        type: array
        items:
          type: number
          exclusiveMinimum: 0
        default: [0.06, 0.08]
        description: stage 1 fits on the largest set of fit frames that one head explains within the first of these bounds (landmark RMS / inter-ocular distance, no jawline; tightest first) at which that set is a majority of the fit frames, else within max_frame_rms_iod (an empty list leaves max_frame_rms_iod alone)
      max_frame_rms_iod:
        type: number
        exclusiveMinimum: 0
        default: 0.12
        description: the loosest bound of stage 1's consensus over its fit frames (see frame_rms_iod_steps); the set that one head explains within it must be a majority, or the video stops
      max_landmark_rms_iod:
        type: number
        exclusiveMinimum: 0
        default: 0.1
        description: a stage 1 whose fit-frame landmark RMS (no jawline) stays above this share of the inter-ocular distance stops the video
      overlay_max_side:
        type: integer
        minimum: 64
        default: 960
  texture:
    type: object
    default: {}
    additionalProperties: false
    description: the video's colour on S_final, and its flat scalp map
    properties:
      model:
        type: string
        default: open
        description: must be the fit's model
      size:
        type: integer
        minimum: 64
        maximum: 8192
        default: 2048
        description: texture side in texels
      frame_step:
        type: integer
        minimum: 1
        default: 2
        description: 'use every n-th registered frame (1: all)'
      max_frames:
        type: integer
        minimum: 0
        default: 90
        description: at most this many frames are projected (a larger step where there are more; 0 no limit)
      depth_scale:
        type: number
        minimum: 0.05
        maximum: 1
        default: 0.125
        description: visibility depth map resolution relative to the frame
      min_cos:
        type: number
        minimum: 0
        exclusiveMaximum: 1
        default: 0.01
        description: views more grazing than this cosine are left out
      exposure:
        type: boolean
        default: true
        description: per-frame, per-channel exposure gains
      delight:
        type: string
        enum: [lambert, none]
        default: lambert
        description: divide out a fitted ambient + key light + camera-side fill (none for heads with hair on top only)
      gain_texel_step:
        type: integer
        minimum: 1
        default: 48
      edge_margin:
        type: number
        minimum: 0
        maximum: 0.1
        default: 0.006
        description: views weigh less within this distance of S_final's outline (fraction of the frame width)
      outline_inset_mm:
        type: number
        minimum: 0
        maximum: 15
        default: 3.0
        description: views whose ray misses S_final shrunk by this much take no weight (mm; 0 weighs them by S_final's own outline)
      skin_below_mm:
        type: number
        minimum: 0
        maximum: 20
        default: 2.0
        description: a hair layer thinner than this (mm) is textured on S_final, the full layer from twice it (0 textures S_outer as given)
      hair_k:
        type: number
        exclusiveMinimum: 0
        maximum: 20
        default: 3.0
        description: the scalp's hair map calls a pixel hair where its albedo is darker than the subject's skin, or of another hue, by more than this many of the skin's spreads
      skin_k:
        type: number
        exclusiveMinimum: 0
        maximum: 20
        default: 1.5
        description: ... and skin within this many (undecided between); below hair_k
      hair_layer_mm:
        type: number
        exclusiveMinimum: 0
        maximum: 50
        default: 3.0
        description: a skin-coloured pixel where the hair layer is thicker than this (mm) is undecided (grey or fair hair on fair skin)
      patch_min_mm2:
        type: number
        minimum: 10
        maximum: 10000
        default: 100.0
        description: an island of the skin's hue ringed by hair, at least this large (mm^2), is a bald patch (skin) despite a thick layer
      patch_brighter_k:
        type: number
        minimum: 0
        maximum: 20
        default: 6.0
        description: a bald patch may be brighter than the face's skin by at most this many of the skin's spreads
      onto_g_mm:
        type: number
        minimum: 0
        maximum: 30
        default: 6.0
        description: take each texel's colour where G lies along its normal, at most this far (mm; 0 keeps S_final)
      scalp_map_size:
        type: integer
        minimum: 32
        default: 512
      scalp_map_max_deg:
        type: number
        minimum: 10
        maximum: 120
        default: 90.0
        description: angular radius of the scalp map around the vertex of the head
      threads:
        type: integer
        minimum: 1
        default: 1
        description: worker processes (one is faster on 2 cores, and lets the evaluation run beside it)
  compare:
    type: object
    default: {}
    additionalProperties: false
    description: a subject's visits compared on the scalp map (first video of the subject in the sheet is the reference)
    properties:
      threshold_sigma:
        type: number
        exclusiveMinimum: 0
        default: 5.0
      min_threshold:
        type: number
        minimum: 0
        default: 12.0
        description: smallest luminance change counted, 8-bit levels
      min_area_mm2:
        type: number
        minimum: 0
        default: 10.0
      smooth_mm:
        type: number
        minimum: 0
        default: 2.0
      flatten_mm:
        type: number
        minimum: 0
        default: 30.0
        description: 'colour-ratio trends wider than this are removed (0: keep)'
      min_view_cos:
        type: number
        minimum: 0
        maximum: 1
        default: 0.3
      changes_in:
        type: string
        enum: [scalp_top, all]
        default: scalp_top
      max_registration_mm:
        type: number
        exclusiveMinimum: 0
        default: 5.0
        description: a comparison whose registration residual exceeds this is flagged unreliable
  qc:
    type: object
    default: {}
    additionalProperties: false
    description: "the verdict of each video (ok, check, failed) and which verdicts the paper's tables use; docs/qc.md gives the figures and their measured distributions"
    properties:
      include:
        type: string
        enum: [ok, check, all]
        default: ok
        description: "which verdicts the paper's tables average over: ok, check or all"
      min_registered_fraction:
        type: number
        minimum: 0
        maximum: 1
        default: 0.8
        description: "check below"
      max_reprojection_px:
        type: number
        minimum: 0
        default: 2.0
        description: "check above"
      min_azimuth_coverage_deg:
        type: number
        minimum: 0
        default: 240.0
        description: "check below"
      fail_azimuth_coverage_deg:
        type: number
        minimum: 0
        default: 120.0
        description: "failed below"
      max_face_disagreement:
        type: number
        minimum: 0
        maximum: 1
        default: 0.34
        description: "check above: share of frontal frames on another face"
      max_stage1_rms_iod:
        type: number
        minimum: 0
        default: 0.08
        description: "check above (stage 1 stops above fit.max_landmark_rms_iod)"
      max_stage2_rms_iod:
        type: number
        minimum: 0
        default: 0.06
        description: "check above"
      fail_stage2_rms_iod:
        type: number
        minimum: 0
        default: 0.15
        description: "failed above"
      g_coverage_mm:
        type: number
        minimum: 0
        default: 10.0
        description: "a vertex within this of G counts as covered"
      min_g_coverage:
        type: number
        minimum: 0
        maximum: 1
        default: 0.7
        description: "check below"
      fail_g_coverage:
        type: number
        minimum: 0
        maximum: 1
        default: 0.4
        description: "failed below"
      max_g_scale_error:
        type: number
        minimum: 0
        default: 0.06
        description: "check when |g_scale - 1| is above"
      fail_g_scale_error:
        type: number
        minimum: 0
        default: 0.15
        description: "failed above"
      max_chamfer_g_mm:
        type: number
        minimum: 0
        default: 8.0
        description: "check above: S_outer's scalp to G (mm)"
      fail_chamfer_g_mm:
        type: number
        minimum: 0
        default: 20.0
        description: "failed above"
      max_face_to_g_mm:
        type: number
        minimum: 0
        default: 5.0
        description: "check above: S_final's face to G (mean, mm)"
      max_hair_mean_mm:
        type: number
        minimum: 0
        default: 40.0
        description: "check above: the hair layer's mean thickness over the scalp (mm)"
      max_hair_spike_share:
        type: number
        minimum: 0
        default: 0.15
        description: "check above: the share of the hair layer's scalp vertices cut back as spikes"
      min_scalp_features:
        type: integer
        minimum: 0
        default: 20
        description: "check below"
      min_crown_seen:
        type: number
        minimum: 0
        maximum: 1
        default: 0.5
        description: check below this share of the crown (the top of the head within 30 degrees of its vertex) seen within 45 degrees of its normal by two registered frames (docs/capturing.md)
      max_sitter_motion_mm:
        type: number
        minimum: 0
        default: 10.0
        description: check above this shift of the sitter's head relative to the room (95th percentile, mm; sfm/summary.json head_frame)
      fail_sitter_motion_mm:
        type: number
        minimum: 0
        default: 40.0
        description: failed above this shift of the sitter's head relative to the room (mm)
      min_sharpness:
        type: number
        minimum: 0
        default: 4.0
        description: "check below"
      max_badly_exposed_share:
        type: number
        minimum: 0
        maximum: 1
        default: 0.25
        description: "check above"
required:
  - samples
additionalProperties: true
