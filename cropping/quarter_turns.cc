// naver/croco's rotation rule (declared in cropping/crops.h). In a file of its own so that
// extraction links it without the crop fitting's libraries (Ceres, OpenCV's calib3d).
#include <cmath>

#include "cropping/crops.h"

namespace xvc {

int SnapRotationDeg(double angle_deg) {
  if (!std::isfinite(angle_deg)) return 0;
  if (angle_deg >= -60 && angle_deg <= 60) return 0;
  const long quarter = std::lround(angle_deg / 90.0);
  return static_cast<int>(((quarter % 4) + 4) % 4) * 90;
}

int InverseQuarterTurn(int rotation_deg) { return (360 - SnapRotationDeg(rotation_deg)) % 360; }

}  // namespace xvc
