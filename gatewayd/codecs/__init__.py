"""Pure codecs: raw wire data <-> field values. No IO, no clock; the simulators reuse them."""
