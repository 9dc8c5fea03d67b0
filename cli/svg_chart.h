// A small log-log line chart as SVG, for the speed-accuracy trade-off the
// benchmark draws (error against time, one curve per method).
#pragma once

#include <string>
#include <vector>

namespace isocast::cli {

struct ChartSeries {
  std::string name;
  std::string color;                 // SVG colour
  bool dashed = false;
  std::vector<double> x, y;          // positive values (log axes)
  std::vector<std::string> labels;   // one per point, may be empty
};

struct Chart {
  std::string title, x_label, y_label;
  std::vector<ChartSeries> series;
};

// Points with a non-positive or non-finite coordinate are left out.
std::string chart_to_svg(const Chart& chart, int width = 720, int height = 480);

}  // namespace isocast::cli
