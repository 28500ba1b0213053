// The quality report's figures (paper Fig. 4b / 5a / 5b analogues), drawn
// with gnuplot from data files kept next to them.
#ifndef UNDRIVEN_ENGINE_TOOLS_EVAL_FIGURES_H_
#define UNDRIVEN_ENGINE_TOOLS_EVAL_FIGURES_H_

#include <map>
#include <string>

#include "Eigen/Core"
#include "absl/status/status.h"
#include "engine/data/dataset.h"

namespace undriven {

// Writes <dir>/<kind>_evolution.png (`feature` over the first 600 frames of
// each method's sequence; empty = the first feature) and
// <dir>/<kind>_distribution.png (its histogram) for the methods in `seqs`
// named GT, Autoregressive, VQ-VAE-F and Ours. InvalidArgument for an
// unknown feature; Internal if gnuplot fails.
absl::Status WriteFigures(const std::string& dir, const FeatureSpec& spec,
                          const std::string& feature,
                          const std::map<std::string, Eigen::MatrixXd>& seqs);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_TOOLS_EVAL_FIGURES_H_
