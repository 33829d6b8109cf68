// Loading a model serialized by Pinocchio's Python bindings (boost text archive: doubles round-trip exactly).
#include <pinocchio/serialization.hpp>
#include <stdexcept>

#include "hil/model/pin.hpp"

namespace hil {
pinocchio::Model PinModelIO::load(const std::string& serialized) {
  pinocchio::Model m;
  try {
    m.loadFromString(serialized);
  } catch (const std::exception& e) {
    throw std::invalid_argument(std::string("not a serialized Pinocchio model: ") + e.what());
  }
  return m;
}
}  // namespace hil
