// Four passive corner suspensions: linear spring-dampers from each mount to a ground anchor (mirrors
// hil/model/suspension.py, `Suspension.wrench_free_flyer`: the force law the plant integrates).
//
// Per corner i with lever a_i = R p_i: F_i = -K (r + a_i - p_i) - C (v + w x a_i) + P_i e_z (world),
// tau = sum a_i x F_i; both rotated into the vehicle frame. The arithmetic is the Python scalar form's, operation
// for operation (the plant's ground truth of both engines agrees bit for bit).
#pragma once

#include <vector>

#include "hil/model/model.hpp"

namespace hil {

// [f; tau] at O in the vehicle frame from the corners (the force law above): R the vehicle's rotation and r its
// position (world), v and w its body velocity and rate (rotated into the world here), K and C per corner (C zero:
// undamped). One arithmetic for the plant's truth (Suspension::wrench_free_flyer) and the controller's belief
// (its vehicle model's linearisation, native/controller/vehicle_model.cpp), operation for operation the Python
// scalar form's.
inline Vec6 corner_wrench(const std::vector<Vec3>& corners, const std::vector<double>& preload, const Vec3& K,
                          const Vec3& C, const Mat3& R, const Vec3& r, const Vec3& v, const Vec3& w) {
  const double r00 = R(0, 0), r01 = R(0, 1), r02 = R(0, 2), r10 = R(1, 0), r11 = R(1, 1), r12 = R(1, 2),
               r20 = R(2, 0), r21 = R(2, 1), r22 = R(2, 2);
  const double rx = r[0], ry = r[1], rz = r[2];
  const double vx = r00 * v[0] + r01 * v[1] + r02 * v[2];
  const double vy = r10 * v[0] + r11 * v[1] + r12 * v[2];
  const double vz = r20 * v[0] + r21 * v[1] + r22 * v[2];
  const double wx = r00 * w[0] + r01 * w[1] + r02 * w[2];
  const double wy = r10 * w[0] + r11 * w[1] + r12 * w[2];
  const double wz = r20 * w[0] + r21 * w[1] + r22 * w[2];
  const double kx = K[0], ky = K[1], kz = K[2];
  const double cx = C[0], cy = C[1], cz = C[2];
  double fx = 0.0, fy = 0.0, fz = 0.0, mx = 0.0, my = 0.0, mz = 0.0;
  for (size_t i = 0; i < corners.size(); ++i) {
    const double px = corners[i][0], py = corners[i][1], pz = corners[i][2], p0 = preload[i];
    const double ax = r00 * px + r01 * py + r02 * pz;
    const double ay = r10 * px + r11 * py + r12 * pz;
    const double az = r20 * px + r21 * py + r22 * pz;
    const double Fx = -kx * (ax + rx - px) - cx * (vx + wy * az - wz * ay);
    const double Fy = -ky * (ay + ry - py) - cy * (vy + wz * ax - wx * az);
    const double Fz = -kz * (az + rz - pz) - cz * (vz + wx * ay - wy * ax) + p0;
    fx += Fx;
    fy += Fy;
    fz += Fz;
    mx += ay * Fz - az * Fy;
    my += az * Fx - ax * Fz;
    mz += ax * Fy - ay * Fx;
  }
  Vec6 out;
  out << r00 * fx + r10 * fy + r20 * fz, r01 * fx + r11 * fy + r21 * fz, r02 * fx + r12 * fy + r22 * fz,
      r00 * mx + r10 * my + r20 * mz, r01 * mx + r11 * my + r21 * mz, r02 * mx + r12 * my + r22 * mz;
  return out;
}

struct Suspension {
  std::vector<Vec3> corners;    // mount points, vehicle frame (m)
  Vec3 K = Vec3::Zero();        // N/m per corner: forward, sideward, vertical
  Vec3 C = Vec3::Zero();        // N s/m per corner
  std::vector<double> preload;  // N, vertical, per corner (solved by the Python side: solve_preloads)

  // [f; tau] at O in the vehicle frame from Pinocchio's free-flyer q (x y z, quaternion x y z w) and v (body twist):
  // the external force Pinocchio's ABA takes on the root joint.
  Vec6 wrench_free_flyer(const double* q, const double* v, bool damped) const {
    const double rx = q[0], ry = q[1], rz = q[2], x = q[3], y = q[4], z = q[5], w = q[6];
    // the rotation from the quaternion, Eigen's formula (as the Python scalar form)
    const double tx = 2.0 * x, ty = 2.0 * y, tz = 2.0 * z;
    const double twx = tx * w, twy = ty * w, twz = tz * w;
    const double txx = tx * x, txy = ty * x, txz = tz * x;
    const double tyy = ty * y, tyz = tz * y, tzz = tz * z;
    const double r00 = 1.0 - (tyy + tzz), r01 = txy - twz, r02 = txz + twy;
    const double r10 = txy + twz, r11 = 1.0 - (txx + tzz), r12 = tyz - twx;
    const double r20 = txz - twy, r21 = tyz + twx, r22 = 1.0 - (txx + tyy);
    Mat3 R;
    R << r00, r01, r02, r10, r11, r12, r20, r21, r22;
    return corner_wrench(corners, preload, K, damped ? C : Vec3(Vec3::Zero()), R, Vec3(rx, ry, rz),
                         Vec3(v[0], v[1], v[2]), Vec3(v[3], v[4], v[5]));
  }
};

}  // namespace hil
