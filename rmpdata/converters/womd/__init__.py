"""The Waymo Open Motion Dataset: read, decode and convert WOMD scenario files, and write them again.

One module per concept: ``tfrecord`` (framing, CRCs), ``wire`` (the vectorised protobuf walker),
``fixed_layout`` (small fixed-layout messages in bulk), ``proto`` (the message classes), ``columns``
(the decoded columns, their consistency rules and their one assembly), ``decode`` (the numpy decoder and
the choice of decoder), ``compiled`` (the Python side of the C decoder ``_fast.c``), ``tables`` (columns
-> the common schema), ``convert`` (the converter stage) and ``writer`` (the native writer).
"""
