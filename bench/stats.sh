# Shared by the bench scripts (source it): summary statistics of whitespace-separated numbers.

# Prints "COUNT MEDIAN MIN" of the numbers in $1 (median: the mean of the two middle values
# for an even count; median and min to one decimal).
count_median_min() {
  echo "$1" | tr ' ' '\n' | grep -v '^$' | sort -g | awk '{v[NR] = $1} END {m = (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2; printf "%d %.1f %.1f", NR, m, v[1]}'
}
