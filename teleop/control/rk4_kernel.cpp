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
// The model is Pinocchio's for a chain of revolute-Z joints only (JointCollectionRZTpl below:
// Pinocchio's own joint and algorithm templates, instantiated here for that one joint type
// instead of its library's for every type), so the compiler sees each joint's operations
// whole. The same operations in the same order: the same numbers, 15-19 % sooner with -O3 (a
// 180-step prediction 1.26-1.27 ms against 1.49-1.56 ms with the library's instances at -O2,
// in two alternated rounds on the development machine).
//
// Memory layout (owned by the caller): `rows` is the workspace's (4, 21) row-major array whose
// row i is [q_i, v_i, a_i]; the state x = [q_0, v_0] is row 0's first 14 entries, stage i's
// state Y_i row i's first 14 and its slope K_i = [v_i, a_i] row i's last 14.

#include <cstdint>

#include <string>

#include <Eigen/Core>
#include <pinocchio/algorithm/aba-derivatives.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/multibody.hpp>

namespace pinocchio {

// A joint collection of the revolute-Z joint alone (and the mimic joint, which Pinocchio's
// model and data code name in any collection; never used here).
template <typename _Scalar, int _Options>
struct JointCollectionRZTpl {
  typedef _Scalar Scalar;
  static constexpr int Options = _Options;
  typedef JointModelRevoluteTpl<Scalar, Options, 2> JointModelRZ;
  typedef JointModelMimicTpl<Scalar, Options, JointCollectionRZTpl> JointModelMimic;
  typedef boost::variant<JointModelRZ, boost::recursive_wrapper<JointModelMimic>>
      JointModelVariant;
  typedef JointDataRevoluteTpl<Scalar, Options, 2> JointDataRZ;
  typedef JointDataMimicTpl<Scalar, Options, JointCollectionRZTpl> JointDataMimic;
  typedef boost::variant<JointDataRZ, boost::recursive_wrapper<JointDataMimic>> JointDataVariant;
};

}  // namespace pinocchio

namespace {

using Model = pinocchio::ModelTpl<double, 0, pinocchio::JointCollectionRZTpl>;
using Data = pinocchio::DataTpl<double, 0, pinocchio::JointCollectionRZTpl>;
using JointModelRZ = pinocchio::JointCollectionRZTpl<double, 0>::JointModelRZ;

constexpr int NQ = 7;
constexpr int ROW = 3 * NQ;

struct Kernel {
  Model model;
  Data data;
  double damping[NQ];
  explicit Kernel(Model m) : model(std::move(m)), data(model) {}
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

// The exact replay's augmented state [q, v, s_q, s_v] (28 entries): the arm's state and its
// sensitivity to D̂, as teleop.control.sensitivity's NumPy loop.
constexpr int NX = 4 * NQ;

// At y's (q, v) under u: q̈ (into a), the Jacobian J = [∂q̈/∂q, ∂q̈/∂q̇] (7 x 14, row-major) with
// the damping's part, and M⁻¹ mirrored from its upper triangle plus 0.0 (minv, row-major), as
// the NumPy loop's computeABADerivatives, where, add, mul and subtract.
inline void derivatives(Kernel &k, const double *u, const double *y, double *a, double *J,
                        double *minv, double *tau) {
  const double *q = y, *v = y + NQ;
  for (int j = 0; j < NQ; ++j) tau[j] = k.damping[j] * v[j];
  for (int j = 0; j < NQ; ++j) tau[j] = u[j] - tau[j];
  pinocchio::computeABADerivatives(k.model, k.data, ConstRef(ConstMap(q, NQ)),
                                   ConstRef(ConstMap(v, NQ)), ConstRef(ConstMap(tau, NQ)));
  const Eigen::MatrixXd &dq = k.data.ddq_dq, &dv = k.data.ddq_dv, &m = k.data.Minv;
  for (int j = 0; j < NQ; ++j) a[j] = k.data.ddq[j];
  for (int i = 0; i < NQ; ++i)
    for (int j = 0; j < NQ; ++j) {
      const double mirrored = (j >= i ? m(i, j) : m(j, i)) + 0.0;
      minv[NQ * i + j] = mirrored;
      J[2 * NQ * i + j] = dq(i, j);
      J[2 * NQ * i + NQ + j] = dv(i, j) - mirrored * k.damping[j];
    }
}

// out[i] = sum over j < cols of A[i][j] * x[j], summed in order from j = 0, for rows i < NQ:
// the NumPy loop's multiply then add.accumulate along the row.
inline void matvec(const double *A, int cols, const double *x, double *out) {
  for (int i = 0; i < NQ; ++i) {
    const double *row = A + cols * i;
    double acc = row[0] * x[0];
    for (int j = 1; j < cols; ++j) {
      const double p = row[j] * x[j];
      acc = acc + p;
    }
    out[i] = acc;
  }
}

// The augmented slope at y: [v, q̈, s_v, J s]; with `du`, first the jump of s_v at y:
// s_v += -(M⁻¹ du) (y is modified; J and M⁻¹ do not depend on s).
inline void exact_slope(Kernel &k, const double *u, double *y, double *out, const double *du,
                        double *J, double *minv, double *tau) {
  derivatives(k, u, y, out + NQ, J, minv, tau);
  if (du != nullptr) {
    double jump[NQ];
    matvec(minv, NQ, du, jump);
    for (int j = 0; j < NQ; ++j) y[3 * NQ + j] = y[3 * NQ + j] + (-jump[j]);
  }
  for (int j = 0; j < NQ; ++j) out[j] = y[NQ + j];
  for (int j = 0; j < NQ; ++j) out[2 * NQ + j] = y[3 * NQ + j];
  matvec(J, 2 * NQ, y + 2 * NQ, out + 3 * NQ);
}

}  // namespace

extern "C" {

// The kernel's version: the Python side refuses a library built from another source.
int teleop_rk4_version() { return 3; }

// A model of `njoints` revolute-Z joints (joint 0 the universe, as in Pinocchio): for joint
// i >= 1, its parent, its placement (R row-major 3 x 3, then p) and its inertia (mass, lever,
// then the 3 x 3 rotational inertia about the centre of mass, row-major); gravity's linear part;
// the armature and the viscous damping (7 each). Returns an opaque handle, or null.
void *teleop_rk4_new(int njoints, const int32_t *parents, const double *placements,
                     const double *inertias, const double *gravity, const double *armature,
                     const double *damping) {
  if (njoints != NQ + 1) return nullptr;
  Model model;
  for (int i = 1; i < njoints; ++i) {
    const double *P = placements + 12 * (i - 1);
    Eigen::Matrix3d R;
    R << P[0], P[1], P[2], P[3], P[4], P[5], P[6], P[7], P[8];
    const pinocchio::SE3 placement(R, Eigen::Vector3d(P[9], P[10], P[11]));
    const auto id = model.addJoint(static_cast<pinocchio::JointIndex>(parents[i]),
                                   JointModelRZ(), placement,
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

// The exact replay: for each segment s < nseg in turn, if jump[s], the jump of the sensitivity
// under du[s] at the segment's start, then n[s] RK4 steps of length h[s] of the augmented ODE
// under the held input u[s], advancing xs (28 entries) in place.
void teleop_rk4_exact(void *handle, double *xs, const double *u, const double *du,
                      const int64_t *jump, const double *h, const int64_t *n, int64_t nseg) {
  Kernel &k = *static_cast<Kernel *>(handle);
  double k1[NX], k2[NX], k3[NX], k4[NX], y[NX], tmp[NX], acc[NX];
  double J[NQ * 2 * NQ], minv[NQ * NQ], tau[NQ];
  for (int64_t s = 0; s < nseg; ++s) {
    const double *us = u + NQ * s;
    const double hs = h[s], c = 0.5 * hs, h6 = hs / 6.0;
    for (int64_t step = 0; step < n[s]; ++step) {
      const double *d = (step == 0 && jump[s]) ? du + NQ * s : nullptr;
      exact_slope(k, us, xs, k1, d, J, minv, tau);
      for (int j = 0; j < NX; ++j) tmp[j] = k1[j] * c;
      for (int j = 0; j < NX; ++j) y[j] = xs[j] + tmp[j];
      exact_slope(k, us, y, k2, nullptr, J, minv, tau);
      for (int j = 0; j < NX; ++j) tmp[j] = k2[j] * c;
      for (int j = 0; j < NX; ++j) y[j] = xs[j] + tmp[j];
      exact_slope(k, us, y, k3, nullptr, J, minv, tau);
      for (int j = 0; j < NX; ++j) tmp[j] = k3[j] * hs;
      for (int j = 0; j < NX; ++j) y[j] = xs[j] + tmp[j];
      exact_slope(k, us, y, k4, nullptr, J, minv, tau);
      // xs + (h/6) (((k1 + 2 k2) + 2 k3) + k4)
      for (int j = 0; j < NX; ++j) tmp[j] = k2[j] * 2.0;
      for (int j = 0; j < NX; ++j) acc[j] = k1[j] + tmp[j];
      for (int j = 0; j < NX; ++j) tmp[j] = k3[j] * 2.0;
      for (int j = 0; j < NX; ++j) acc[j] = acc[j] + tmp[j];
      for (int j = 0; j < NX; ++j) acc[j] = acc[j] + k4[j];
      for (int j = 0; j < NX; ++j) acc[j] = acc[j] * h6;
      for (int j = 0; j < NX; ++j) xs[j] = xs[j] + acc[j];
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
