// hil._native: the shared floor's compiled parts, for the Python API and the equality tests.
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/stl/string.h>

#include "dbc_table.hpp"
#include "hil/e2e.hpp"
#include "hil/model/model.hpp"

namespace nb = nanobind;
using namespace nb::literals;

NB_MODULE(_native, m) {
  m.doc() = "mobman-hil compiled floor: the DBC codec (cantools-generated) and the Pinocchio model";
  m.def(
      "e2e_crc",
      [](nb::bytes payload, const std::string& message) {
        const int k = dbc::index_of_name(message.c_str());
        if (k < 0) throw nb::value_error(("no message " + message + " in the DBC").c_str());
        const auto& info = dbc::MESSAGES[k];
        return hil::e2e_crc(reinterpret_cast<const uint8_t*>(payload.c_str()), info.e2e_length,
                            info.e2e_data_ids);
      },
      "payload"_a, "message"_a, "The E2E profile-2 CRC byte of `payload` for `message` (byte 0 ignored).");

  nb::class_<hil::PinModel>(m, "PinModel")
      .def(nb::init<const std::string&>(), "serialized"_a)
      .def_prop_ro("nq", &hil::PinModel::nq)
      .def_prop_ro("nv", &hil::PinModel::nv)
      .def("frame_id", &hil::PinModel::frame_id)
      .def("joint_id", &hil::PinModel::joint_id)
      .def("aba", nb::overload_cast<const hil::VecX&, const hil::VecX&, const hil::VecX&>(&hil::PinModel::aba),
           nb::rv_policy::copy)
      .def("aba_fext",
           nb::overload_cast<const hil::VecX&, const hil::VecX&, const hil::VecX&, int, const hil::Vec6&>(
               &hil::PinModel::aba),
           nb::rv_policy::copy)
      .def("crba", &hil::PinModel::crba, nb::rv_policy::copy)
      .def("nle", &hil::PinModel::nle, nb::rv_policy::copy)
      .def("gravity_torques", &hil::PinModel::gravity_torques, nb::rv_policy::copy)
      .def("com", &hil::PinModel::com)
      .def("integrate", &hil::PinModel::integrate)
      .def("frame_translation", [](hil::PinModel& p, const hil::VecX& q, int f) {
        p.forward_kinematics(q);
        return p.frame_translation(f);
      })
      .def("frame_jacobian", [](hil::PinModel& p, const hil::VecX& q, int f) {
        hil::Mat6X J;
        p.frame_jacobian(q, f, J);
        return J;
      });
}
