"""Reading and writing data: flow files, benchmark layouts, video, events, output paths.

* :mod:`flowavoid.io.util`      small bounded readers every layout shares (images checked from the
  header before decoding, regular files only);
* :mod:`flowavoid.io.base`      the values data sets yield and the dataset-format registry
  :data:`~flowavoid.io.base.DATASET_FORMATS`;
* :mod:`flowavoid.io.datasets`  open a data set by format or detect its format;
* one module per layout: ``middlebury``, ``sintel``, ``kitti``, ``cdnet``, ``davis``, ``folder``
  (and ``flo`` for Middlebury ``.flo`` files);
* :mod:`flowavoid.io.video`, :mod:`flowavoid.io.events`  the run's video and JSON Lines outputs;
* :mod:`flowavoid.io.paths`     output paths that never destroy data (every command checks its
  outputs there).
"""
