#!/usr/bin/env bash
# Regenerates reference.csv: the coordinates of tests/geo's reference points according to PROJ's
# cs2cs and GeographicLib's GeoConvert -- tools independent of cvml's own code paths.
# Made with PROJ 9.1.1 (Debian 12 proj-bin) and GeographicLib 2.1.2 (geographiclib-tools):
#   bash tests/data/geo/make_reference.sh > tests/data/geo/reference.csv
# Columns:
#   name,lat,lon                       input, WGS84 degrees
#   merc_x,merc_y                      cs2cs EPSG:4326 -> EPSG:3857 (metres)
#   utm_zone,utm_e,utm_n               GeoConvert -u -p 6 (standard zone, N/S hemisphere; "n"/"s" = UPS)
#   gamma_deg,k                        GeoConvert -c -p 9 (convergence, point scale)
#   bng_e,bng_n                        cs2cs EPSG:4326 -> EPSG:27700 (British National Grid), where
#                                      the point is in the British Isles, else empty
set -euo pipefail
cd "$(dirname "$0")"
echo "name,lat,lon,merc_x,merc_y,utm_zone,utm_e,utm_n,gamma_deg,k,bng_e,bng_n"
while IFS=, read -r name lat lon bng; do
  [[ -z "$name" || "$name" == \#* ]] && continue
  merc=""
  if awk -v l="$lat" 'BEGIN{exit !(l <= 85.0511287798 && l >= -85.0511287798)}'; then
    merc=$(echo "$lat $lon" | cs2cs -f %.6f EPSG:4326 EPSG:3857 | awk '{print $1","$2}')
  else
    merc=","
  fi
  utm=$(echo "$lat $lon" | GeoConvert -u -p 6 | awk '{print $1","$2","$3}')
  conv=$(echo "$lat $lon" | GeoConvert -c -p 9 | awk '{print $1","$2}')
  b=","
  if [[ "$bng" == "bng" ]]; then
    b=$(echo "$lat $lon" | cs2cs -f %.6f EPSG:4326 EPSG:27700 | awk '{print $1","$2}')
  fi
  echo "$name,$lat,$lon,$merc,$utm,$conv,$b"
done < points.txt
