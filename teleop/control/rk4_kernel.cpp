// The RK4 stage loop of teleop.control.integrate.Rk4Workspace, compiled, to bring the RK4
// integrations to the cost of their dynamics. Built by `python -m teleop.control.kernel build`
// (the Makefile's install step) and called through ctypes; without it the same loop runs in
// NumPy.
//
// Every arithmetic operation is the one the NumPy loop performs, on the same operands in the
// same order, element by element (no FMA contraction: -ffp-contract=off), and the dynamics are
// Pinocchio's own `aba` (the LOCAL convention, as pin.aba's default), so both loops give the
// same result bit for bit (tests/test_kernel.py checks it).
//
// Memory layout (owned by the caller): `rows` is the workspace's (4, 21) row-major array whose
// row i is [q_i, v_i, a_i]; the state x = [q_0, v_0] is row 0's first 14 entries, stage i's
// state Y_i row i's first 14 and its slope K_i = [v_i, a_i] row i's last 14.

#include <cstdint>

#include <string>

#include <Eigen/Core>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/multibody.hpp>

namespace {

constexpr int NQ = 7;
constexpr int ROW = 3 * NQ;

struct Kernel {
  pinocchio::Model model;
  pinocchio::Data data;
  double damping[NQ];
  explicit Kernel(pinocchio::Model m) : model(std::move(m)), data(model) {}
};

using ConstRef = Eigen::Ref<const Eigen::VectorXd>;
using ConstMap = Eigen::Map<const Eigen::VectorXd>;

// a = aba(q, v, u - d * v), as the NumPy loop's mul, sub and aba.
inline void stage(Kernel &k, const double *u, double *row, double *tau) {
  const double *q = row, *v = row + NQ;
  double *a = row + 2 * NQ;
  for (int j = 0; j < NQ; ++j) tau[j] = k.damping[j] * v[j];
  for (int j = 0; j < NQ; ++j) tau[j] = u[j] - tau[j];
  const Eigen::VectorXd &ddq = pinocchio::aba(
      k.model, k.data, ConstRef(ConstMap(q, NQ)), ConstRef(ConstMap(v, NQ)),
      ConstRef(ConstMap(tau, NQ)), pinocchio::Convention::LOCAL);
  for (int j = 0; j < NQ; ++j) a[j] = ddq[j];
}

// Y_next = x + c * K_i (14 entries), as mul(k_i, c, tmp) then add(x, tmp, y_next).
inline void advance(const double *x, const double *k, double c, double *y) {
  double tmp[2 * NQ];
  for (int j = 0; j < 2 * NQ; ++j) tmp[j] = k[j] * c;
  for (int j = 0; j < 2 * NQ; ++j) y[j] = x[j] + tmp[j];
}

}  // namespace

extern "C" {

// The kernel's version: the Python side refuses a library built from another source.
int teleop_rk4_version() { return 2; }

// A model of `njoints` revolute-Z joints (joint 0 the universe, as in Pinocchio): for joint
// i >= 1, its parent, its placement (R row-major 3 x 3, then p) and its inertia (mass, lever,
// then the 3 x 3 rotational inertia about the centre of mass, row-major); gravity's linear part;
// the armature and the viscous damping (7 each). Returns an opaque handle, or null.
void *teleop_rk4_new(int njoints, const int32_t *parents, const double *placements,
                     const double *inertias, const double *gravity, const double *armature,
                     const double *damping) {
  if (njoints != NQ + 1) return nullptr;
  pinocchio::Model model;
  for (int i = 1; i < njoints; ++i) {
    const double *P = placements + 12 * (i - 1);
    Eigen::Matrix3d R;
    R << P[0], P[1], P[2], P[3], P[4], P[5], P[6], P[7], P[8];
    const pinocchio::SE3 placement(R, Eigen::Vector3d(P[9], P[10], P[11]));
    const auto id = model.addJoint(static_cast<pinocchio::JointIndex>(parents[i]),
                                   pinocchio::JointModelRZ(), placement,
                                   "joint" + std::to_string(i));
    const double *Y = inertias + 13 * (i - 1);
    Eigen::Matrix3d I;
    I << Y[4], Y[5], Y[6], Y[7], Y[8], Y[9], Y[10], Y[11], Y[12];
    model.inertias[id] =
        pinocchio::Inertia(Y[0], Eigen::Vector3d(Y[1], Y[2], Y[3]), pinocchio::Symmetric3(I));
  }
  if (model.nq != NQ || model.nv != NQ) return nullptr;
  model.gravity.linear(Eigen::Vector3d(gravity[0], gravity[1], gravity[2]));
  for (int j = 0; j < NQ; ++j) model.armature[j] = armature[j];
  auto *k = new Kernel(std::move(model));
  for (int j = 0; j < NQ; ++j) k->damping[j] = damping[j];
  return k;
}

void teleop_rk4_free(void *handle) { delete static_cast<Kernel *>(handle); }

// For each segment s < nseg in turn: n[s] RK4 steps of length h[s] under the held input
// u[s] (7 entries), advancing x (rows' row 0) in place; rows keeps the last step's stages.
void teleop_rk4_run(void *handle, double *rows, const double *u, const double *h,
                    const int64_t *n, int64_t nseg) {
  Kernel &k = *static_cast<Kernel *>(handle);
  double *x = rows, *r1 = rows + ROW, *r2 = rows + 2 * ROW, *r3 = rows + 3 * ROW;
  double tau[NQ], acc[2 * NQ], twice1[2 * NQ], twice2[2 * NQ];
  for (int64_t s = 0; s < nseg; ++s) {
    const double *us = u + NQ * s;
    const double hs = h[s], c = 0.5 * hs, h6 = hs / 6.0;
    for (int64_t step = 0; step < n[s]; ++step) {
      stage(k, us, x, tau);             // k1 = f0(x, u)
      advance(x, x + NQ, c, r1);        // Y2 = x + (h/2) k1
      stage(k, us, r1, tau);            // k2
      advance(x, r1 + NQ, c, r2);       // Y3 = x + (h/2) k2
      stage(k, us, r2, tau);            // k3
      advance(x, r2 + NQ, hs, r3);      // Y4 = x + h k3
      stage(k, us, r3, tau);            // k4
      // x + (h/6) (((k1 + 2 k2) + 2 k3) + k4)
      for (int j = 0; j < 2 * NQ; ++j) twice1[j] = r1[NQ + j] * 2.0;
      for (int j = 0; j < 2 * NQ; ++j) twice2[j] = r2[NQ + j] * 2.0;
      for (int j = 0; j < 2 * NQ; ++j) acc[j] = x[NQ + j] + twice1[j];
      for (int j = 0; j < 2 * NQ; ++j) acc[j] = acc[j] + twice2[j];
      for (int j = 0; j < 2 * NQ; ++j) acc[j] = acc[j] + r3[NQ + j];
      for (int j = 0; j < 2 * NQ; ++j) acc[j] = acc[j] * h6;
      for (int j = 0; j < 2 * NQ; ++j) x[j] = x[j] + acc[j];
    }
  }
}

// Whether the 7 joint positions at q lie in [lower, upper] (closed; false for a NaN), as
// Rk4Workspace.inside_limits.
static bool inside(const double *q, const double *lower, const double *upper) {
  for (int j = 0; j < NQ; ++j)
    if (!(q[j] <= upper[j] && q[j] >= lower[j])) return false;
  return true;
}

// The plant's step: if x's joints are inside the limits, one RK4 step of h under u, and 1 if
// stages 2-4 stayed inside too; 0 otherwise (the caller then redoes the step with the limit
// stops). As the workspace's inside_limits(False), steps(u, h, 1), inside_limits(True).
int teleop_rk4_plant_step(void *handle, double *rows, const double *u, double h,
                          const double *lower, const double *upper) {
  if (!inside(rows, lower, upper)) return 0;
  const int64_t one = 1;
  teleop_rk4_run(handle, rows, u, &h, &one, 1);
  for (int i = 1; i < 4; ++i)
    if (!inside(rows + ROW * i, lower, upper)) return 0;
  return 1;
}

}  // extern "C"
