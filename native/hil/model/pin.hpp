// Internal: Pinocchio's model and data (only model.cpp and model_io.cpp include this).
#pragma once
#include <pinocchio/multibody.hpp>

#include "hil/model/model.hpp"

namespace hil {
struct PinModel::Impl {
  pinocchio::Model model;
  pinocchio::Data data;
  explicit Impl(pinocchio::Model m) : model(std::move(m)), data(model) {}
};
struct PinModelIO {
  static pinocchio::Model load(const std::string& serialized);
};
}  // namespace hil
