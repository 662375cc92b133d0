"""What measures and presents a model: evaluation over KITTI trees, the model card, ``emr bench``,
training curves and the colour pictures of the outputs."""
