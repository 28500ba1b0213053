#include "server/metrics.h"

namespace undriven {

ServerMetrics::ServerMetrics(prometheus::Registry* r) {
  sessions_ = &prometheus::BuildGauge()
                   .Name("undriven_sessions_active")
                   .Help("Sessions by mode")
                   .Register(*r);
  rejected_ = &prometheus::BuildCounter()
                   .Name("undriven_rejected_requests_total")
                   .Help("Requests refused, by reason")
                   .Register(*r);
  reloads_ = &prometheus::BuildCounter()
                  .Name("undriven_model_reloads_total")
                  .Help("Model load attempts by result (loaded, failed)")
                  .Register(*r);
  version_ = &prometheus::BuildGauge()
                  .Name("undriven_model_version")
                  .Help("Version being served")
                  .Register(*r);
  frames_generated_ = &prometheus::BuildCounter()
                           .Name("undriven_frames_generated_total")
                           .Help("Frames generated for all sessions")
                           .Register(*r)
                           .Add({});
  frames_late_ = &prometheus::BuildCounter()
                      .Name("undriven_frames_late_total")
                      .Help("Frames generated more than one frame period after they were due")
                      .Register(*r)
                      .Add({});
  bytes_sent_ = &prometheus::BuildCounter()
                     .Name("undriven_stream_bytes_sent_total")
                     .Help("Serialized bytes of frame stream messages written")
                     .Register(*r)
                     .Add({});
  streams_open_ = &prometheus::BuildGauge()
                       .Name("undriven_frame_streams_open")
                       .Help("Subscribe and Drive calls whose frame stream is open")
                       .Register(*r)
                       .Add({});
  connections_refused_ =
      &prometheus::BuildCounter()
           .Name("undriven_connections_refused_total")
           .Help(
               "Connections closed on arrival because the process's file "
               "descriptors were at or near RLIMIT_NOFILE (server/accept_guard.h)")
           .Register(*r)
           .Add({{"reason", "fd_limit"}});
  fd_limit_ = &prometheus::BuildGauge()
                   .Name("undriven_fd_limit")
                   .Help("The process's RLIMIT_NOFILE after start (raised to the hard limit)")
                   .Register(*r)
                   .Add({});
  crowd_characters_ = &prometheus::BuildGauge()
                           .Name("undriven_crowd_characters")
                           .Help("Characters animated in crowds (CreateCrowd), over all crowds")
                           .Register(*r)
                           .Add({});
  frames_reset_ = &prometheus::BuildCounter()
                       .Name("undriven_frames_reset_total")
                       .Help(
                           "Generated frames that were not finite: the session repeated its "
                           "last good frame instead")
                       .Register(*r)
                       .Add({});
  helper_frames_ = &prometheus::BuildCounter()
                        .Name("undriven_frames_stepped_by_helper_total")
                        .Help(
                            "Of undriven_frames_generated_total, the frames the second stepping "
                            "thread stepped (--step_threads=2; the two claim a batch's chunks as "
                            "they get to them)")
                        .Register(*r)
                        .Add({});
  lateness_ = &prometheus::BuildHistogram()
                   .Name("undriven_frame_lateness_seconds")
                   .Help("Generation time minus due time of paced frames")
                   .Register(*r)
                   .Add({}, prometheus::Histogram::BucketBoundaries{
                                0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 1.0});
  step_latency_ =
      &prometheus::BuildHistogram()
           .Name("undriven_batch_step_seconds")
           .Help("Wall time of one batched policy step")
           .Register(*r)
           .Add({}, prometheus::Histogram::BucketBoundaries{0.00005, 0.0001, 0.0002, 0.0005, 0.001,
                                                            0.002, 0.005, 0.01, 0.02, 0.05});
  batch_size_ = &prometheus::BuildHistogram()
                     .Name("undriven_batch_size")
                     .Help("Sessions per batched policy step")
                     .Register(*r)
                     .Add({}, prometheus::Histogram::BucketBoundaries{1, 2, 4, 8, 16, 32, 64, 128,
                                                                      256, 512, 1024, 2048, 4096});
}

}  // namespace undriven
