#include "geometry/arkitscenes.h"

#include <gtest/gtest.h>

TEST(Traj, ParsesRealLine) {
  const auto row = xvc::ParseTrajLine(
      "1627.68140546 -1.5545600446434271 1.532901960141653 0.883467254271724 0.0450016 0.0506107 -0.000194237", "x", 1);
  EXPECT_NEAR(row.timestamp_s, 1627.68140546, 1e-9);
}
