// A small BAL bundle adjuster on Ceres, the comparison for `parallax bundle-adjust`.
// Same model as the BAL files: P = R(r) X + t, p = -P.xy / P.z,
// pixel = f (1 + k1 |p|^2 + k2 |p|^4) p, all 9 camera parameters refined.
// Usage: ceres_bal PROBLEM.txt [--threads N] [--huber S] [--solver dense_schur|sparse_schur|iterative_schur]
#include <ceres/ceres.h>
#include <ceres/rotation.h>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

struct Reprojection {
  Reprojection(double x, double y) : x(x), y(y) {}
  template <typename T>
  bool operator()(const T* cam, const T* point, T* res) const {
    T p[3];
    ceres::AngleAxisRotatePoint(cam, point, p);
    p[0] += cam[3]; p[1] += cam[4]; p[2] += cam[5];
    T u = -p[0] / p[2], v = -p[1] / p[2];
    T r2 = u * u + v * v;
    T d = T(1.0) + r2 * (cam[7] + cam[8] * r2);
    res[0] = cam[6] * d * u - T(x);
    res[1] = cam[6] * d * v - T(y);
    return true;
  }
  double x, y;
};

int main(int argc, char** argv) {
  if (argc < 2) { std::fprintf(stderr, "usage: ceres_bal PROBLEM.txt [--threads N] [--huber S] [--solver S]\n"); return 2; }
  int threads = 1; double huber = 0.0; std::string solver = "dense_schur";
  for (int i = 2; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--threads")) threads = std::atoi(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--huber")) huber = std::atof(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--solver")) solver = argv[i + 1];
  }
  FILE* f = std::fopen(argv[1], "r");
  if (!f) { std::perror(argv[1]); return 1; }
  int nc, np, no;
  if (std::fscanf(f, "%d %d %d", &nc, &np, &no) != 3) return 1;
  std::vector<int> oc(no), op(no);
  std::vector<double> ox(no), oy(no), cams(9 * nc), pts(3 * np);
  for (int k = 0; k < no; ++k) if (std::fscanf(f, "%d %d %lf %lf", &oc[k], &op[k], &ox[k], &oy[k]) != 4) return 1;
  for (double& v : cams) if (std::fscanf(f, "%lf", &v) != 1) return 1;
  for (double& v : pts) if (std::fscanf(f, "%lf", &v) != 1) return 1;
  std::fclose(f);
  ceres::Problem problem;
  for (int k = 0; k < no; ++k) {
    auto* cost = new ceres::AutoDiffCostFunction<Reprojection, 2, 9, 3>(new Reprojection(ox[k], oy[k]));
    problem.AddResidualBlock(cost, huber > 0 ? new ceres::HuberLoss(huber) : nullptr, &cams[9 * oc[k]], &pts[3 * op[k]]);
  }
  ceres::Solver::Options opt;
  opt.linear_solver_type = solver == "sparse_schur" ? ceres::SPARSE_SCHUR
                         : solver == "iterative_schur" ? ceres::ITERATIVE_SCHUR : ceres::DENSE_SCHUR;
  opt.num_threads = threads;
  opt.max_num_iterations = 50;
  opt.minimizer_progress_to_stdout = false;
  ceres::Solver::Summary s;
  auto t0 = std::chrono::steady_clock::now();
  ceres::Solve(opt, &problem, &s);
  double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("{\"initial_cost\": %.9e, \"final_cost\": %.9e, \"initial_rmse_px\": %.6f, \"final_rmse_px\": %.6f, \"iterations\": %d, \"time_s\": %.4f}\n",
              s.initial_cost, s.final_cost, std::sqrt(2 * s.initial_cost / no), std::sqrt(2 * s.final_cost / no),
              (int)s.iterations.size() - 1, secs);
  return 0;
}
