"""The runtime path of a pair: onnxruntime session, Predictor, image decoding and resizing, and
the output folders ``emr infer`` writes."""
