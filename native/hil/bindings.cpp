// hil._native: the shared floor's compiled parts, for the Python API and the equality tests.
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/stl/function.h>
#include <nanobind/stl/map.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <chrono>
#include <cstring>

#include "dbc_table.hpp"
#include "hil/codec.hpp"
#include "hil/e2e.hpp"
#include "hil/secoc.hpp"
#include "hil/model/model.hpp"

namespace nb = nanobind;
using namespace nb::literals;

void bind_udp_edge(nb::module_& m);  // udp_edge_bindings.cpp

namespace {
int message_index(const std::string& name) {
  const int k = dbc::index_of_name(name.c_str());
  if (k < 0) throw nb::key_error(name.c_str());
  return k;
}

// a values dict (signal name -> physical value; protocol signals may be left out) -> the message's array
hil::Values values_of(int k, const nb::dict& d) {
  const auto& m = dbc::MESSAGES[k];
  hil::Values v{};
  std::array<bool, dbc::MAX_SIGNALS> seen{};
  for (auto [key, val] : d) {
    const std::string name = nb::cast<std::string>(key);
    int j = 0;
    while (j < m.n_signals && name != m.signals[j].name) ++j;
    if (j == m.n_signals) throw hil::EncodeError(std::string(m.name) + ": no signal " + name);
    v[j] = nb::cast<double>(val);
    seen[j] = true;
  }
  for (int j = 0; j < m.n_signals; ++j)
    if (!seen[j] && j != m.i_crc && j != m.i_counter && j != m.i_mac)
      throw hil::EncodeError(std::string(m.name) + ": signal " + m.signals[j].name + " missing");
  return v;
}

nb::dict dict_of(int k, const hil::Values& v) {
  const auto& m = dbc::MESSAGES[k];
  nb::dict d;
  for (int j = 0; j < m.n_signals; ++j) d[m.signals[j].name] = v[j];
  return d;
}
}  // namespace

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

  nb::exception<hil::EncodeError> encode_error(m, "EncodeError", PyExc_ValueError);
  nb::exception<hil::NotASender>(m, "NotASender", encode_error);

  m.def("message_names", [] {
    std::vector<std::string> out;
    for (const auto& msg : dbc::MESSAGES) out.emplace_back(msg.name);
    return out;
  });

  nb::class_<hil::Codec>(m, "Codec")
      .def(
          "__init__",
          [](hil::Codec* self, const std::vector<std::string>& nodes, const std::vector<std::string>& consumed,
             const std::map<std::string, nb::bytes>& keys, bool require_auth, int max_counter_delta,
             const std::string& node_label, hil::TripGet trip_get, hil::TripSet trip_set) {
            hil::CodecConfig cfg;
            cfg.any_sender = nodes.empty();
            for (const auto& n : nodes) {
              int i = 0;
              while (i < dbc::N_NODES && n != dbc::NODE_NAMES[i]) ++i;
              if (i == dbc::N_NODES) throw nb::value_error(("no node " + n + " in the DBC").c_str());
              cfg.sender_nodes |= 1u << i;
            }
            for (const auto& c : consumed) cfg.consumed |= 1u << message_index(c);
            for (const auto& [name, key] : keys) cfg.keys[name] = std::string(key.c_str(), key.size());
            cfg.require_auth = require_auth;
            cfg.max_counter_delta = max_counter_delta;
            cfg.node_label = node_label;
            new (self) hil::Codec(std::move(cfg), hil::TripStore{std::move(trip_get), std::move(trip_set)});
          },
          "nodes"_a, "consumed"_a, "keys"_a, "require_auth"_a, "max_counter_delta"_a, "node_label"_a,
          "trip_get"_a, "trip_set"_a)
      .def(
          "encode",
          [](hil::Codec& c, const std::string& name, const nb::dict& values) {
            const int k = message_index(name);
            hil::RawFrame f;
            c.encode(k, values_of(k, values), f);
            return std::make_pair(f.id, nb::bytes(reinterpret_cast<const char*>(f.data), f.dlc));
          },
          "name"_a, "values"_a, "(frame id, data) of a ready-to-send frame; raises EncodeError")
      .def(
          "decode",
          [](hil::Codec& c, uint32_t id, nb::bytes data, int flags, double t) {
            hil::RawFrame f;
            f.id = id;
            f.flags = static_cast<uint8_t>(flags);
            f.t = t;
            const size_t n = std::min<size_t>(data.size(), 8);
            f.dlc = static_cast<uint8_t>(data.size() > 8 ? 255 : n);  // longer than classic CAN: a wrong DLC
            std::memcpy(f.data, data.c_str(), n);
            hil::Decoded out;
            std::string detail;
            c.decode(f, out, &detail);
            nb::object name = out.msg >= 0 ? nb::cast(std::string(dbc::MESSAGES[out.msg].name)) : nb::none();
            nb::object values = out.reason == hil::Reason::NONE ? nb::object(dict_of(out.msg, out.values)) : nb::none();
            return nb::make_tuple(hil::reason_name(out.reason), name, values, out.lost, detail);
          },
          "id"_a, "data"_a, "flags"_a, "t"_a,
          "(reason ('' if accepted), message name or None, values or None, lost, detail)")
      .def("stats", &hil::Codec::stats)
      .def("accepted",
           [](const hil::Codec& c) {
             std::map<std::string, uint64_t> out;
             for (int k = 0; k < dbc::N_MESSAGES; ++k)
               if (c.accepted()[k]) out[dbc::MESSAGES[k].name] = c.accepted()[k];
             return out;
           })
      .def("lost",
           [](const hil::Codec& c) {
             std::map<std::string, uint64_t> out;
             for (int k = 0; k < dbc::N_MESSAGES; ++k)
               if (c.lost()[k]) out[dbc::MESSAGES[k].name] = c.lost()[k];
             return out;
           })
      .def("auth_state",
           [](const hil::Codec& c) {
             nb::dict out;
             for (const auto& [name, a] : c.auth_state()) {
               nb::dict d;
               d["synced"] = a.synced, d["attack"] = a.attack, d["attacks"] = a.attacks;
          d["failures"] = a.failures, d["trip"] = a.trip;
               out[name.c_str()] = d;
             }
             return out;
           })
      .def_prop_ro("rejected_total", &hil::Codec::rejected_total);

  m.def(
      "bench_codec",
      [](hil::Codec& tx, hil::Codec& rx, const std::string& name, const nb::dict& values, int n) {
        // the compiled codec's own cost, as the compiled cores pay it: encode + decode of one frame, timed
        // one frame at a time (steady_clock) so the caller can take percentiles
        const int k = message_index(name);
        const hil::Values v = values_of(k, values);
        std::vector<double> ns(static_cast<size_t>(n));
        hil::RawFrame f;
        hil::Decoded d;
        for (int i = 0; i < n; ++i) {
          const auto t0 = std::chrono::steady_clock::now();
          tx.encode(k, v, f);
          rx.decode(f, d);
          const auto t1 = std::chrono::steady_clock::now();
          if (d.reason != hil::Reason::NONE) throw nb::value_error("bench_codec: a frame was rejected");
          ns[static_cast<size_t>(i)] = std::chrono::duration<double, std::nano>(t1 - t0).count();
        }
        return ns;
      },
      "tx"_a, "rx"_a, "name"_a, "values"_a, "n"_a);

  bind_udp_edge(m);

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
