// The server's Prometheus metrics. One ServerMetrics per server, registered
// on a registry the caller owns (no globals), so tests can read them.
#ifndef UNDRIVEN_SERVER_METRICS_H_
#define UNDRIVEN_SERVER_METRICS_H_

#include <memory>
#include <string>

#include "prometheus/counter.h"
#include "prometheus/family.h"
#include "prometheus/gauge.h"
#include "prometheus/histogram.h"
#include "prometheus/registry.h"

namespace undriven {

class ServerMetrics {
 public:
  explicit ServerMetrics(prometheus::Registry* registry);

  prometheus::Gauge& SessionsActive(const std::string& mode) {
    return sessions_->Add({{"mode", mode}});
  }
  prometheus::Counter& Rejected(const std::string& reason) {
    return rejected_->Add({{"reason", reason}});
  }
  prometheus::Counter& Reloads(const std::string& model, const std::string& result) {
    return reloads_->Add({{"model", model}, {"result", result}});
  }
  prometheus::Gauge& ModelVersion(const std::string& model) {
    return version_->Add({{"model", model}});
  }

  prometheus::Counter& frames_generated() { return *frames_generated_; }
  prometheus::Counter& frames_late() { return *frames_late_; }
  prometheus::Counter& bytes_sent() { return *bytes_sent_; }
  prometheus::Gauge& streams_open() { return *streams_open_; }
  prometheus::Gauge& crowd_characters() { return *crowd_characters_; }
  prometheus::Counter& frames_reset() { return *frames_reset_; }
  prometheus::Counter& helper_frames() { return *helper_frames_; }
  prometheus::Histogram& lateness() { return *lateness_; }
  prometheus::Histogram& step_latency() { return *step_latency_; }
  prometheus::Histogram& batch_size() { return *batch_size_; }

 private:
  prometheus::Family<prometheus::Gauge>* sessions_;
  prometheus::Family<prometheus::Counter>* rejected_;
  prometheus::Family<prometheus::Counter>* reloads_;
  prometheus::Family<prometheus::Gauge>* version_;
  prometheus::Counter* frames_generated_;
  prometheus::Counter* frames_late_;
  prometheus::Counter* bytes_sent_;
  prometheus::Gauge* streams_open_;
  prometheus::Gauge* crowd_characters_;
  prometheus::Counter* frames_reset_;
  prometheus::Counter* helper_frames_;
  prometheus::Histogram* lateness_;
  prometheus::Histogram* step_latency_;
  prometheus::Histogram* batch_size_;
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_METRICS_H_
