// Telling what a motion shows, to measure named control: a multinomial
// logistic regression on window statistics (each channel's mean, standard
// deviation and speed over a window of frames), trained on real labelled
// clips and asked what generated clips of a requested label look like. And
// how restless a body is: the RMS angle of each joint's local rotation from
// its mean over a window.
#ifndef UNDRIVEN_ENGINE_METRICS_RECOGNISER_H_
#define UNDRIVEN_ENGINE_METRICS_RECOGNISER_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "engine/data/motion.h"

namespace undriven {

// Per channel: mean, standard deviation, then mean absolute frame-to-frame
// change, of frames [start, start + length).
Eigen::VectorXd WindowStats(const Eigen::MatrixXd& frames, int start, int length);

// Windows of `length` frames every `hop` frames inside each sequence (a
// sequence shorter than `length` gives none), as rows of WindowStats; `owner`
// is each row's sequence index.
Eigen::MatrixXd SlidingWindowStats(const std::vector<Eigen::MatrixXd>& seqs, int length, int hop,
                                   std::vector<int>* owner);

class Recogniser {
 public:
  // Rows of `x` are examples, `y` their classes in [0, classes). Features are
  // standardised by the examples' own statistics; the weights minimise the
  // mean cross-entropy plus l2 / 2 |W|^2 by full-batch gradient descent with
  // momentum. REQUIRES: x.rows() == y.size() > 0.
  static Recogniser Train(const Eigen::MatrixXd& x, const std::vector<int>& y, int classes,
                          double l2 = 1e-3, int iterations = 400);
  int classes() const { return static_cast<int>(w_.rows()); }
  // The likeliest class of each row.
  std::vector<int> Predict(const Eigen::MatrixXd& x) const;

 private:
  Eigen::RowVectorXd mean_, inv_std_;
  Eigen::MatrixXd w_;  // classes x d
  Eigen::VectorXd b_;
};

// A body's joint groups, by joint name: "upper body" (spine, chest, neck,
// head, shoulders), "arms" (upper / lower arms, hands, elbows, wrists) and
// "legs" (upper / lower legs, knees, feet, toes).
inline constexpr int kJointGroups = 3;
const char* JointGroupName(int group);

// Per joint group, the RMS angle (radians) of every joint's local rotation
// (the "<Joint>_r6_<k>" channels of `spec`) from its mean rotation over
// windows of `window` frames (every window / 2 frames), over all windows of
// all sequences (raw units). A group with no joint in the rig is -1.
std::vector<double> JointSpread(const FeatureSpec& spec, const std::vector<Eigen::MatrixXd>& seqs,
                                int window);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_METRICS_RECOGNISER_H_
