// The compiled controller's configuration from what controller/compiled.py passes (the inverse of its
// `native_config`: the nested dict it builds out of the validated ControllerConfig) and the codec's from the
// engine's constructor arguments; for controller._native's Engine (bindings.cpp).
#pragma once

#include <nanobind/nanobind.h>

#include <map>
#include <string>
#include <vector>

#include "controller/config.hpp"
#include "hil/codec.hpp"

namespace ctrl {

ControllerConfig parse_config(const nanobind::dict& c);
hil::CodecConfig codec_config(const std::vector<std::string>& consumed,
                              const std::map<std::string, nanobind::bytes>& keys, bool require_auth,
                              int max_counter_delta);

}  // namespace ctrl
