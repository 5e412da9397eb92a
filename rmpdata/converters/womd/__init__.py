"""The Waymo Open Motion Dataset: TFRecord framing, protobuf wire format, the columnar decoder, the
converter (:mod:`rmpdata.converters.womd.convert`) and the native writer (:mod:`rmpdata.converters.womd.writer`)."""
