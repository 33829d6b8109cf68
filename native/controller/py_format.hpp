// Python's formatting of floats, for the refusals that quote numbers: the compiled engine's texts are the
// reference's own, character for character (tests/native/test_controller_native.py compares them).
#pragma once

#include <charconv>
#include <cstdio>
#include <string>

namespace ctrl {

// Python's repr of a float (shortest round trip, '.0' on integers), for refusals that quote numbers
inline std::string py_float(double v) {
  char buf[64];
  auto res = std::to_chars(buf, buf + sizeof buf, v);
  std::string s(buf, res.ptr);
  if (s.find_first_of(".eEn") == std::string::npos) s += ".0";  // 2 -> 2.0 (inf/nan have an 'n')
  return s;
}

// printf-style, for the reference's f"{x:.3f}"
inline std::string fmt(const char* f, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, f, v);
  return buf;
}

}  // namespace ctrl
